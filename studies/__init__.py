"""Workflows over the float reference: the paper's figures, studies, sweeps, tuning and
Monte Carlo. Imports sim and common, never the bus side, the C tooling or the CLI."""
