"""Calibration and measurement over XCP on CAN, the master's side: the XCP
master on pyxcp (:mod:`.xcp`: connect, flash pages, DAQ lists) and the
A2L description of the slave (:mod:`.a2l`).

May import: ``bus``, ``firmware_model`` and the base modules of ``hil``."""
