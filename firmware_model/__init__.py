"""Firmware emulation: the controller as the STM32 would run it."""
