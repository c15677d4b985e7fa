"""Many runs at once: sweeps over a grid of settings and their maps
(:mod:`.sweep`, :mod:`.maps`), the worker pool they share (:mod:`.pool`),
and test suites with pass criteria, reports and the pytest plugin
(:mod:`.testing`).

May import: :mod:`hil.settings`, :mod:`hil.analysis` and what they may
import."""
