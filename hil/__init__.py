"""HIL bridge: the bus (python-can, the Unix-socket hub, vcan), the plant-emulator and
controller nodes (Python and C), the runner, run logs, timing, and the fault layer."""
