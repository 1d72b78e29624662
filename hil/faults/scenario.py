"""The fault matrix's scenario: a shipped or file scenario started *on* its reference, so
the tracking RMS measures the faults, not the start-up transient. Its own small module so
that the process-fault nodes (hil.faults.procnode) start without importing the matrix."""

from __future__ import annotations

import dataclasses

from sim.scenario import Scenario, load_scenario, started_on_reference


def fault_scenario(base: str = "paper-a") -> Scenario:
    """`base` (a shipped name or a TOML path; paper-a: circle, 2 kg load at 0.05 m / 30 deg)
    starting on its reference."""
    sc = started_on_reference(load_scenario(base))
    return dataclasses.replace(sc, name=f"{sc.name}-on-reference")
