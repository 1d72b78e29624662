"""The SocketCAN C controller node (firmware/port/socketcan/fm_can_node.c) as a runner node.

`ensure_built()` exports the protocol C (`protocol.export`, what `ddmr protocol export`
writes) into the build directory and builds the node from the firmware sources with it.
`write_setup()` writes what the node cannot compute itself without floats: the integer
configuration, the start pose and one quantised reference sample per drive period (the
same conversion as firmware.fixed_controller); with factory_params the configuration words
are the board's factory set instead, FM_CONFIG_PAPER's (hil.runner.factory_config: the
paper's robot, what a board boots on before a host pushes its set over the host link:
`--await-params 1` then waits for that commit). `load_records()` turns its per-step rows into
the controller columns of hil.controller_node (telemetry converted from its Q formats).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from common.errors import DdmrError
from firmware import cbuild
from firmware.cbind import config_words
from firmware.fixed_controller import fixed_config
from firmware_model import qformats as qf
from firmware_model.boundary import angle_to_bam, angle_to_turns48, from_q, to_q32, turns48_to_angle
from firmware_model.config import PAPER_PARAMS, quantize_config
from hil.controller_node import CONTROLLER_COLUMNS
from protocol.params import max_feedback_counts_per_period
from sim.reference import build_reference
from sim.scenario import Scenario


class CNodeError(DdmrError):
    """The C node could not be built or its records could not be read."""


def ensure_built(build_dir: Path | None = None) -> Path:
    try:
        return cbuild.build_with_protocol("socketcan", build_dir=build_dir).socketcan_node
    except (OSError, cbuild.FirmwareBuildError) as exc:
        raise CNodeError(f"building the C node: {exc}") from exc


def write_setup(scenario: Scenario, n_steps: int, path: Path, *, factory_params: bool = False) -> None:
    # the factory set: FM_CONFIG_PAPER (firmware/port/mps2-an386/fm_config_paper.c, generated
    # from the same PAPER_PARAMS); the node's parameter store boots on these words
    cfg = quantize_config(PAPER_PARAMS) if factory_params else fixed_config(scenario)
    ini = scenario.initial
    turns, frac = angle_to_turns48(ini.theta_rad)
    bound = max_feedback_counts_per_period(scenario, 2.0)
    refs = build_reference(scenario, n_steps + n_steps // 4 + 100).samples()
    lines = [" ".join(map(str, config_words(cfg)))]
    lines.append(
        f"{to_q32(ini.x_m, qf.FRAC_POS)} {to_q32(ini.y_m, qf.FRAC_POS)} {frac} {turns} "
        f"{0.0 if bound is None else bound!r} {scenario.rates.inner_dt_s!r} {len(refs)} "
        # the robot the node checks the drive's DriveConstants against
        f"{int(scenario.drive.encoder_cpr)} {round(scenario.drive.supply_v * 1000.0)}"
    )
    for r in refs:
        th = angle_to_bam(r.theta_rad)
        lines.append(
            f"{to_q32(r.x_m, qf.FRAC_POS)} {to_q32(r.y_m, qf.FRAC_POS)} {th - (1 << 32) if th >= 1 << 31 else th} "
            f"{to_q32(r.v_mps, qf.FRAC_VEL)} {to_q32(r.w_radps, qf.FRAC_VEL)}"
        )
    path.write_text("\n".join(lines) + "\n")


def command(exe: Path, *, channel: str, mode: str, out_dir: Path, n_steps: int, extra: list[str]) -> list[str]:
    return [
        str(exe), "--channel", channel, "--mode", mode, "--setup", str(out_dir / "c_node_setup.txt"),
        "--rows", str(out_dir / "controller_rows.txt"), "--stats", str(out_dir / "controller_stats.json"),
        "--steps", str(n_steps), *extra,
    ]


def load_records(out_dir: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    try:
        with warnings.catch_warnings():  # a node that never ran (refused the drive) wrote no row
            warnings.simplefilter("ignore", UserWarning)
            raw = np.loadtxt(out_dir / "controller_rows.txt", dtype=np.int64, ndmin=2)
        stats = json.loads((out_dir / "controller_stats.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise CNodeError(f"C node records in {out_dir}: {exc}") from exc
    raw = raw.reshape(-1, 18)
    n = raw.shape[0]
    f = np.float64
    cols: dict[str, np.ndarray] = {c: np.zeros(n, dtype=f) for c in CONTROLLER_COLUMNS}
    cols["k"] = raw[:, 0].astype(f)
    cols["enc_r"], cols["enc_l"] = raw[:, 1].astype(f), raw[:, 2].astype(f)
    cols["u_r_mv"], cols["u_l_mv"] = raw[:, 3].astype(f), raw[:, 4].astype(f)
    for i, (name, frac) in enumerate(
        (("u_r_v", qf.FRAC_VOLT), ("u_l_v", qf.FRAC_VOLT), ("v_cmd_mps", qf.FRAC_VEL), ("w_cmd_radps", qf.FRAC_VEL),
         ("v_meas_mps", qf.FRAC_VEL), ("w_meas_radps", qf.FRAC_VEL), ("f0hat_v_mps2", qf.FRAC_ACC),
         ("f0hat_w_radps2", qf.FRAC_ACC), ("x_odo_m", qf.FRAC_POS), ("y_odo_m", qf.FRAC_POS)),
        start=5,
    ):
        cols[name] = np.array([from_q(int(v), frac) for v in raw[:, i]], dtype=f)
    cols["theta_odo_rad"] = np.array([turns48_to_angle(int(t), int(fr)) for t, fr in raw[:, 15:17]], dtype=f)
    cols["saturated"] = raw[:, 17].astype(f)
    return cols, stats
