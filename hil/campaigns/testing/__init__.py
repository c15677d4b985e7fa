"""Test automation (``hil test``, docs/reference/suite-file.md): suite files of cases with
pass criteria (:mod:`.suite`, :mod:`.asserts`) over a run's signals
(:mod:`.signals`), run in lock-step or on the rig (:mod:`.runner`), with
margins, JUnit XML and an HTML report (:mod:`.report`), and a pytest plugin
(:mod:`.plugin`).

May import: what :mod:`hil.campaigns` may import, and :mod:`hil.campaigns.sweep`."""
