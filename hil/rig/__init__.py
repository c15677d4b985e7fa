"""The CAN rig: the plant node (``plant.py``, the real-time master), the
controller node's process (``controller.py``), the capture (``capture.py``)
and the supervisor that runs all three as separate OS processes
(``supervisor.py``, ``hil run``), with a keeper per CPU that keeps it from
halting for the run (``idle.py``). The plant node runs the loop of
:mod:`hil.loop` with the bus as its link stage and a real-time clock as its
pace stage; everything between the nodes crosses the bus as frames of
``bus/flexarm.dbc``."""
