"""Settings to runs: every firmware and board setting's default, written
once (:mod:`.defaults`), the one builder from settings to a firmware
configuration, its gains and a run's table (:mod:`.builder`: the derived
defaults, ``latency_ticks = "auto"``, the paper's gains), and how sweep
and suite files read a setting's values (:mod:`.values`). The command
line, sweep files and suite files all produce settings and call the
builder.

May import: :mod:`hil.analysis` and what it may import."""
