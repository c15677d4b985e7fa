"""The CAN rig: the plant node (``plant.py``, the real-time master), the
controller node's process (``controller.py``), the capture node
(``capture.py``) and the supervisor that runs all three as separate OS
processes (``supervisor.py``, ``hil run``), with a keeper per CPU that keeps
it from halting for the run (``idle.py``); what every rig process shares
(stopping, scheduling, the READY/GO start) in ``process.py``, the host's
stolen time in ``host.py``, the run's summary in ``summary.py``, a board on
the bus as a back-end in ``external.py``. The plant node runs the loop of
:mod:`hil.engine.loop` with the bus as its link stage and a real-time clock
as its pace stage; everything between the nodes crosses the bus as frames
of ``bus/flexarm.dbc``.

May import: :mod:`hil.settings`, :mod:`hil.engine` and what they may
import; never a command."""
