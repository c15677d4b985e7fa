"""flexarm-hil: hardware-in-the-loop emulation for a 2-DOF flexible-joint arm.

The packages by concern, lowest first (docs/explanation/architecture.md):
``design``, ``engine``, ``analysis``, ``settings``, ``campaigns`` and
``calibration``, ``rig`` and ``view``, then the command line
(``commands``, ``cli``); the base modules ``errors``, ``signals`` and
``outputs`` serve them all. Each package's ``__init__`` says what it owns
and what it may import; every import points down.

May import: ``bus``, ``firmware_model``, ``plant_fmu``."""
