"""The Python beside the C tree: build it (cbuild), bind it (cbind, c_controller,
c_drive), trace it (ctrace), generate its config (cgen), run it on the Cortex-M4 under
QEMU (m4bench), and the fixed-point twin as a sim controller (fixed_controller)."""
