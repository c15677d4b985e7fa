"""CAN bus between plant and controller (DBC contract, transports, capture)."""
