"""HIL bridge: CAN protocol, plant-emulator and controller nodes, runner, CLI."""
