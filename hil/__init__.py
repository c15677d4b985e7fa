"""flexarm-hil: hardware-in-the-loop emulation for a 2-DOF flexible-joint arm."""

__version__ = "0.1.0"
