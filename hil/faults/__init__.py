"""Fault injection for the HIL loop: a faulty python-can bus wrapper, a receiver-side
tracker of what was accepted, the fault matrix behind `ddmr faults` (docs/FAULTS.md)."""
