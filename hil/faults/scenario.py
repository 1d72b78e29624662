"""The fault matrix's scenario: a shipped or file scenario started *on* its reference, so
the tracking RMS measures the faults, not the start-up transient. Its own small module so
that the process-fault nodes (hil.faults.procnode) start without importing the matrix."""

from __future__ import annotations

import dataclasses

from sim.scenario import InitialState, Scenario, load_scenario


def fault_scenario(base: str = "paper-a") -> Scenario:
    """`base` (a shipped name or a TOML path; paper-a: circle, 2 kg load at 0.05 m / 30 deg)
    starting on its reference."""
    sc = load_scenario(base)
    tr = sc.trajectory
    ini = InitialState(x_m=tr.x0_m, y_m=tr.y0_m, theta_rad=tr.theta0_rad, v_mps=tr.v_mps, w_radps=tr.w_radps)
    return dataclasses.replace(sc, initial=ini, name=f"{sc.name}-on-reference")
