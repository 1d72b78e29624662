"""Cross-checks between the twins: fixed point against float (compare), the C against
the model (firmware_report), Monte Carlo of the fixed point, and the benchmarks."""
