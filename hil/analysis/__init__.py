"""Checks built on the engine: gain-table validation before flashing
(:mod:`.validate`), the Cortex-M4 build's cycle budget and ``--latency auto``
(:mod:`.budget`), and the export of a table for the target's self-test
(:mod:`.target`).

May import: :mod:`hil.engine` and what it may import."""
