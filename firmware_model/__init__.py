"""Fixed-point firmware model: the Python twin of the MCU C controller (integer-only at run time)."""
