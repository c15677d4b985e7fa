"""The engine: the one staged loop (:mod:`.loop`: sense, link, plant, pace),
the plant's side of the commands (:mod:`.receiver`), the CAN bus in
virtual time (:mod:`.bustime`), faults (:mod:`.faults`), scenarios
(:mod:`.scenario`, ``scenarios/*.toml``), firmware in the loop in
lock-step (:mod:`.lockstep`), the same loop compiled (:mod:`.native`,
``c/fa_engine.c``), the run spec (:mod:`.spec`) and a scenario's report
(:mod:`.report`).

May import: :mod:`hil.design` and what it may import."""
