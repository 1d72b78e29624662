"""Frama-C Eva's proof that the firmware's integer code has no runtime error.

`run_eva()` runs Eva (Frama-C's abstract interpreter) over the firmware's core sources and
the harness firmware/proof/fm_eva_harness.c, which drives fm_init, fm_reset and a run of
fm_tick calls with every configuration the quantizer can produce and any encoder words and
reference samples (its header states each range). Eva then either proves each operation
free of undefined behaviour (overflow, shift, division, uninitialised read...) for all of
those inputs at once, or emits an alarm at it. The result gives the alarm count, the
properties Eva could neither prove nor refute (the contract hypotheses, see
firmware/proof/fm_contract_check.c), the statement coverage and the wall time, so a test
can pin "0 alarms" and a report can print the figures.

Three targets (`run_eva(target=...)`):
- "core" (the default): the controller, entry point main of fm_eva_harness.c.
- "params": the parameter service (src/fm_params.c), entry point eva_params_main of the
  same harness: init, FM_EVA_PARAM_REQUESTS requests of any kind with any arguments, then
  the committed configuration bound with fm_init and `ticks` ticks run with it.
- "refstream": the reference stream (src/fm_refstream.c), entry point eva_refstream_main of
  the same harness: the constants of any configuration, a reset at any pose, then `ticks`
  operations of any kind with any arguments (RefSample parts, velocity setpoints, outer ticks).
- "drive": the drive-side protocol kit (src/ddmr_drive.c with the exported ddmr_e2e.c,
  written into the temporary directory as firmware/misra.py does), harness
  firmware/proof/drive_eva_harness.c: any config init accepts, any port results, then
  `steps` steps of any frame / periodic calls (0: an unbounded loop, Eva's fixpoint
  covers every number of steps).

Frama-C runs with cwd firmware/ and writes only into a temporary directory (its session
and log files), never into the tree. A missing frama-c, a parse error or a timeout raises
EvaError with Frama-C's own message (the CLI prints it as one line, exit 2).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from common.errors import DdmrError

FIRMWARE_DIR = Path(__file__).resolve().parent
HARNESS = Path("proof") / "fm_eva_harness.c"
DRIVE_HARNESS = Path("proof") / "drive_eva_harness.c"

# The translation units of the controller, relative to firmware/ (the Makefile's CORE).
CORE_SOURCES: tuple[str, ...] = (
    "src/fm_qsqrt.c",
    "src/fm_qfal.c",
    "src/fm_qtrig.c",
    "src/fm_sin_table.c",
    "src/fm_controller.c",
    "src/fm_params.c",
    "src/fm_refstream.c",
)
# The drive kit's own source (the exported ddmr_e2e.c is added from the temporary export).
DRIVE_SOURCES: tuple[str, ...] = ("src/ddmr_drive.c",)

TARGETS: tuple[str, ...] = ("core", "params", "drive", "refstream")

# ILP32 like the Cortex-M4 (int and long 32 bits); the code uses <stdint.h> types only.
MACHDEP = "x86_32"
DEFAULT_TICKS = 24  # > one outer period of the paper config (inner_per_outer + 2 = 12)
DEFAULT_PRECISION = 1  # Eva's meta-option; the harness's unrolls and splits do the rest
DEFAULT_TIMEOUT_S = 600.0
DEFAULT_PARAM_TICKS = 4  # ticks run with the committed configuration (target "params")
DEFAULT_PARAM_REQUESTS = 6  # parameter requests before the binding (the harness's default)
DEFAULT_DRIVE_STEPS = 0  # 0: the drive harness's unbounded step loop (a fixpoint)
DEFAULT_REF_OPS = 12  # reference stream operations (target "refstream")
DRIVE_PRECISION = 0  # the drive kit's states stay precise enough at 0 (with the bitwise domain)

# "params": fm_config_check's and fm_params_commit's return states kept apart by result, and
# room for the harness's partitions (write ids, "a commit succeeded"), so that the
# configuration a commit returns is the one fm_config_check accepted.
_PARAMS_OPTS: tuple[str, ...] = (
    "-eva-split-return-function",
    "fm_config_check:0,fm_params_commit:0,fm_init:0",
    "-eva-slevel-function",
    "fm_params_commit:1000,fm_config_check:1000,eva_params_main:1000,fm_scale_ok:100,"
    "fm_inverse_ok:100,fm_init:100",
)
# "drive": the bitwise domain keeps the latched fault bits exact, so that the kit's bounded
# recursion (send_raw -> go_bus_off -> fault -> send_status -> send_raw, which stops once
# BUS_OFF is latched in FAULT) ends within the unrolled depth.
_DRIVE_OPTS: tuple[str, ...] = ("-eva-domains", "bitwise", "-eva-unroll-recursive-calls", "8")
# Eva's way of saying that it cut a recursion and used a (generated) specification instead:
# the analysis would no longer be sound, so it is an error here, not a result.
_RECURSION_CUT = re.compile(r"Recursive call to \w+ without a specification|for recursive calls")

# Functions of the harness itself (main and its eva_any_* draws), left out of the coverage.
_HARNESS_FUNC = re.compile(r"^(main|eva_\w+)$")

_ALARM_HEAD = re.compile(r"^\[eva:alarm\] (?P<loc>\S+:\d+): Warning: ?(?P<rest>.*)$")
_ALARM_COUNT = re.compile(r"^\s*(?P<n>\d+|No) alarms? generated by the analysis")
_FUNC_COVER = re.compile(r"^\s*(?P<name>\w+): (?P<done>\d+) stmts out of (?P<total>\d+) \(")


class EvaError(DdmrError):
    """frama-c is missing, failed (parse error, bad option) or ran out of time."""


@dataclass(frozen=True, kw_only=True)
class EvaResult:
    """What one Eva run found.

    alarms / alarm_lines: Eva's alarms (possible runtime errors), "file:line: message";
    unproven: ACSL properties with status unknown or invalid (the contracts Eva assumes),
    same form; coverage_pct: statements Eva reached over all statements of the analysed
    firmware functions (the harness's own functions excluded), weighted by statement count;
    functions_analysed: the firmware functions Eva reached, sorted; seconds: wall time.
    """

    alarms: int
    alarm_lines: tuple[str, ...]
    unproven: tuple[str, ...]
    coverage_pct: float
    functions_analysed: tuple[str, ...]
    ticks: int
    precision: int
    seconds: float
    frama_c_version: str
    target: str = "core"


def eva_command(
    *,
    ticks: int,
    precision: int,
    sources: tuple[str, ...],
    harness: str,
    target: str = "core",
    protocol_dir: str = "",
) -> list[str]:
    """The frama-c command line (cwd firmware/), also quoted in docs/FIRMWARE.md.

    -eva-auto-loop-unroll 64 unrolls fm_diag_reset's per-signal loop, so every counter is
    initialised strongly (a merged loop would leave "maybe uninitialized" counters); the
    metrics pass after -then prints Eva's per-function statement coverage. ticks is the
    tick count for "core" and "params" and the step count for "drive" (0: unbounded)."""
    if target == "drive":
        cpp = f"-cpp-extra-args=-Iinclude -I{protocol_dir} -DDRIVE_EVA_STEPS={ticks}"
        extra: tuple[str, ...] = _DRIVE_OPTS
    elif target == "params":
        cpp = f"-cpp-extra-args=-Iinclude -Iport/replay -DFM_EVA_PARAM_TICKS={ticks}"
        extra = ("-main", "eva_params_main", *_PARAMS_OPTS)
    elif target == "refstream":
        cpp = f"-cpp-extra-args=-Iinclude -Iport/replay -DFM_EVA_REF_OPS={ticks}"
        # the constants' states kept apart by fm_refstream_config's result (0: every field written)
        extra = ("-main", "eva_refstream_main", "-eva-split-return-function", "fm_refstream_config:0")
    else:
        cpp = f"-cpp-extra-args=-Iinclude -Iport/replay -DFM_EVA_TICKS={ticks}"
        extra = ()
    return [
        "frama-c",
        "-machdep",
        MACHDEP,
        cpp,
        *sources,
        harness,
        *extra,
        "-eva",
        "-eva-precision",
        str(precision),
        "-eva-auto-loop-unroll",
        "64",
        "-eva-warn-undefined-pointer-comparison",
        "none",
        "-then",
        "-metrics",
        "-metrics-eva-cover",
    ]


def frama_c_version() -> str:
    """`frama-c -version` (e.g. "25.0-beta (Manganese)"); EvaError when it is not installed."""
    exe = shutil.which("frama-c")
    if exe is None:
        raise EvaError("frama-c is not installed (Debian: apt-get install frama-c-base)")
    res = subprocess.run([exe, "-version"], capture_output=True, text=True, check=False, timeout=60)
    if res.returncode != 0:
        raise EvaError(f"frama-c -version failed: {(res.stderr or res.stdout).strip()}")
    return res.stdout.strip()


def _blocks(log: str) -> list[tuple[str, str]]:
    """Each `[eva:alarm] loc: Warning:` message with its indented continuation, joined."""
    out: list[tuple[str, str]] = []
    lines = log.splitlines()
    i = 0
    while i < len(lines):
        m = _ALARM_HEAD.match(lines[i])
        i += 1
        if m is None:
            continue
        parts = [m.group("rest").strip()] if m.group("rest").strip() else []
        while i < len(lines) and lines[i].startswith("  ") and not lines[i].startswith("["):
            parts.append(lines[i].strip())
            i += 1
        out.append((m.group("loc"), " ".join(parts)))
    return out


def parse_log(log: str) -> tuple[int, tuple[str, ...], tuple[str, ...], float, tuple[str, ...]]:
    """(alarms, alarm_lines, unproven, coverage_pct, functions) from Eva's and metrics' output.

    The alarm count is Eva's own summary line (checked against the messages found); a
    message ending in "got status unknown/invalid" is a property status, not an alarm."""
    alarm_lines: list[str] = []
    unproven: list[str] = []
    for loc, msg in _blocks(log):
        (unproven if "got status" in msg else alarm_lines).append(f"{loc}: {msg}")
    counts = [m.group("n") for line in log.splitlines() if (m := _ALARM_COUNT.match(line))]
    if not counts:
        raise EvaError("no Eva summary in frama-c's output (analysis did not finish?)\n" + log[-2000:])
    alarms = 0 if counts[-1] == "No" else int(counts[-1])
    done = 0
    total = 0
    funcs: list[str] = []
    for line in log.splitlines():
        m = _FUNC_COVER.match(line)
        if m is None or _HARNESS_FUNC.match(m.group("name")):
            continue
        done += int(m.group("done"))
        total += int(m.group("total"))
        if int(m.group("done")) > 0:
            funcs.append(m.group("name"))
    if total == 0:
        raise EvaError("no per-function coverage in frama-c's output (metrics -metrics-eva-cover)")
    return alarms, tuple(alarm_lines), tuple(unproven), 100.0 * done / total, tuple(sorted(funcs))


def run_eva(
    *,
    target: str = "core",
    ticks: int | None = None,
    precision: int | None = None,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    replace_sources: Mapping[str, Path] | None = None,
) -> EvaResult:
    """Run Eva over one target (TARGETS) and its harness; never writes into the source tree.

    ticks: "core" ticks (default DEFAULT_TICKS), "params" ticks after the commit (default
    DEFAULT_PARAM_TICKS), "drive" steps (default DEFAULT_DRIVE_STEPS, 0 = unbounded).
    precision: Eva's meta-option (default DEFAULT_PRECISION, DRIVE_PRECISION for "drive").
    replace_sources maps a source of the target (as in CORE_SOURCES / DRIVE_SOURCES, e.g.
    "src/fm_qfal.c") to another file analysed in its place: the tests analyse a deliberately
    broken copy to show that the check can fail. Raises EvaError if frama-c is missing,
    fails, cuts a recursion or exceeds timeout_s."""
    if target not in TARGETS:
        raise EvaError(f"target {target!r}: allowed {list(TARGETS)}")
    if ticks is None:
        ticks = {"core": DEFAULT_TICKS, "params": DEFAULT_PARAM_TICKS, "drive": DEFAULT_DRIVE_STEPS,
                 "refstream": DEFAULT_REF_OPS}[target]
    if precision is None:
        precision = DRIVE_PRECISION if target == "drive" else DEFAULT_PRECISION
    min_ticks = 0 if target == "drive" else 1
    if ticks < min_ticks or not 0 <= precision <= 11:
        raise EvaError(
            f"ticks = {ticks}, precision = {precision}: allowed ticks >= {min_ticks}, precision 0..11"
        )
    own = DRIVE_SOURCES if target == "drive" else CORE_SOURCES
    replace = dict(replace_sources or {})
    unknown = sorted(set(replace) - set(own))
    if unknown:
        raise EvaError(f"replace_sources: {unknown} are not core sources {list(own)}")
    version = frama_c_version()
    sources = tuple(str(Path(replace[s]).resolve()) if s in replace else s for s in own)
    with tempfile.TemporaryDirectory(prefix="ddmr-eva-") as tmp:
        proto = ""
        harness = str(HARNESS)
        if target == "drive":
            from protocol.export import export  # the generated C the kit includes (ddmr_e2e.h)

            proto_dir = Path(tmp) / "protocol"
            export(proto_dir)
            proto = str(proto_dir)
            sources = (*sources, str(proto_dir / "ddmr_e2e.c"))
            harness = str(DRIVE_HARNESS)
        cmd = eva_command(
            ticks=ticks, precision=precision, sources=sources, harness=harness, target=target, protocol_dir=proto
        )
        # Session files (default ./.frama-c) go to the temporary directory, not the tree.
        cmd[1:1] = ["-session", str(Path(tmp) / "session")]
        t0 = time.monotonic()
        try:
            # Frama-C resolves relative paths against $PWD, not the process's cwd: set both.
            env = {**os.environ, "PWD": str(FIRMWARE_DIR)}
            res = subprocess.run(
                cmd, cwd=FIRMWARE_DIR, env=env, capture_output=True, text=True, check=False, timeout=timeout_s
            )
        except subprocess.TimeoutExpired as exc:
            raise EvaError(f"frama-c Eva ran longer than {timeout_s:g} s (target {target}, ticks = {ticks})") from exc
        seconds = time.monotonic() - t0
        log = res.stdout + res.stderr
    if res.returncode != 0:
        raise EvaError(f"frama-c failed (exit {res.returncode}): {log.strip()[-3000:]}")
    cut = _RECURSION_CUT.search(log)
    if cut is not None:
        raise EvaError(f"Eva cut a recursion ({cut.group(0)}): raise -eva-unroll-recursive-calls")
    alarms, alarm_lines, unproven, coverage_pct, funcs = parse_log(log)
    if alarms != len(alarm_lines):
        raise EvaError(f"Eva reports {alarms} alarms but {len(alarm_lines)} alarm messages were parsed")
    return EvaResult(
        alarms=alarms,
        alarm_lines=alarm_lines,
        unproven=unproven,
        coverage_pct=coverage_pct,
        functions_analysed=funcs,
        ticks=ticks,
        precision=precision,
        seconds=seconds,
        frama_c_version=version,
        target=target,
    )
