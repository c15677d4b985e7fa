"""The contract between the plant node and the controller node, which both
import and neither owns: the board's words and their scaling
(:mod:`bus.board`), the number formats (:mod:`bus.formats`), the CAN frames
(``flexarm.dbc``, :mod:`bus.frames`), and the transports and captures that
carry and keep them (:mod:`bus.transports`, :mod:`bus.capture`).

Nothing here imports ``hil``, ``plant_fmu`` or ``firmware_model``.
"""
