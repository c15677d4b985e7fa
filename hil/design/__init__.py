"""The control design, with no plant run: the paper's numbers
(:mod:`.paper`), the LQR-KI design on the linearised arm (:mod:`.lqr`)
and the sampled loop with latency and its spectral radius
(:mod:`.discrete`).

May import: ``bus``, ``firmware_model``, ``plant_fmu`` and the base modules
of ``hil`` (:mod:`hil.errors`, :mod:`hil.signals`, :mod:`hil.outputs`)."""
