"""`ddmr firmware build|report`: builds every C firmware variant and measures it.

`build_all` compiles the host library and trace runners, the blank port, then records the
firmware model's 20 s closed loop on paper-a as an integer trace and compiles it into the
Cortex-M4 replay images (the whole run, and its first BENCH_TICKS ticks for the
instruction trace). `firmware_report` runs the checks and returns the figures:
- c_*: the C firmware (host) and firmware_model side by side over 20 s closed loops of
  paper-a, paper-b and figure8, every output and state word compared every tick;
- m4_bit_exact: the Cortex-M4 ELF in QEMU mps2-an386 replays the recorded trace and
  compares every tick's outputs, status and state digest with the model's;
- m4 sizes and symbols of the controller image (fm_m4.elf);
- m4 instructions (exact, from QEMU's execution log) and estimated cycles
  (firmware.m4bench: Cortex-M4 instruction timings) per tick over the bench window,
  worst tick and mean, and the share of a 168 MHz core at the scenario's rates (the
  default gain preset, quiet); the inner step's cycles again with the paper preset (its
  sgn(s) is the other branch of the switching term), from a bench image of its own;
- opt_levels_bit_exact: the optimisation levels (of OPT_LEVELS) at which both the host
  trace runner (the recorded paper-a trace and firmware.ctrace's extreme trace) and the
  Cortex-M4 replay image in QEMU give every tick's outputs and state digest of the model;
- sanitizers_clean: the UBSan+ASan runner over the same two traces: exit 0, bit-exact;
- inner_tick_stack_bytes: the deepest call chain below fm_tick on the Cortex-M4 at -O2
  (GCC's -fstack-usage frames along its -fcallgraph-info graph, firmware.stack), and at -O0;
- the drive kit's Cortex-M4 text (`ddmr firmware build` builds the kit too);
- misra_*: cppcheck's MISRA C:2012 addon over the core and the kit against the deviation
  record (firmware.misra): findings outside the record, findings it covers, its entries,
  and entries that match nothing;
- eva_*: Frama-C Eva over the controller from its harness (firmware.eva): alarms, the
  statement coverage, the contract properties it assumes without proving them;
- port_*: the controller board's STM32F405 port (firmware/port/stm32f405/): flash and RAM of
  the real link, its worst-case stack (GCC's frames of the linked objects, every interrupt
  priority level nested on the main stack), and the QEMU netduinoplus2 run of its QEMU image
  (ticks, overruns, watchdog feeds, the painted stack).
The last two (`proofs`) take a minute; the tests run them on their own.
"""

from __future__ import annotations

import dataclasses
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from common.errors import DdmrError
from firmware import cbuild, cgen, ctrace, m4bench
from firmware.c_controller import lockstep_closed_loop, record_closed_loop
from firmware.stack import StackError, helper_graph, load_graph, worst_path

SCENARIOS = ("paper-a", "paper-b", "figure8")
REPLAY_SCENARIO = "paper-a"
BENCH_PRESET = "paper"  # the second bench image's `[gains] preset`
DURATION_S = 20.0
BENCH_TICKS = 300
CORE_HZ = 168_000_000
OPT_LEVELS = ("O0", "O2", "Os", "O3")  # -O levels checked bit-exact (the images are -O2)
STACK_ROOT = "fm_tick"
PORT_BOARD = "stm32f405"
# The port's stack roots: thread mode (reset -> main), then one list of handlers per
# pre-emption level, lowest first (ctrl_board.h's priorities; HardFault -1, NMI -2). Each
# level adds its deepest handler and one exception frame: 8 words, no FPU context (the FPU
# is off and the image has no FPU instruction), + 4 bytes of alignment padding.
PORT_THREAD_ROOT = "Reset_Handler"
PORT_LEVELS = (("TIM2_IRQHandler",), ("CAN1_RX0_IRQHandler", "CAN1_TX_IRQHandler"),
               ("HardFault_Handler", "fault_handler"), ("NMI_Handler",))
PORT_EXCEPTION_FRAME_BYTES = 36
PORT_QEMU_TIMEOUT_S = 120.0


class FirmwareError(DdmrError):
    """Building or running the C firmware failed (the tool's message follows)."""


def _write_if_changed(path: Path, text: str) -> None:
    if not path.exists() or path.read_text() != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def build_all(build_dir: Path | None = None, *, duration_s: float = DURATION_S) -> cbuild.Artefacts:
    """Host library, trace runners (every OPT_LEVELS level), blank port, the drive kit, and
    the Cortex-M4 images with a fresh trace (the SocketCAN node is built apart, by
    hil.c_node.ensure_built: it also needs the exported protocol C)."""
    art, _ = _build_with_trace(build_dir, duration_s)
    return art


def _build_with_trace(build_dir: Path | None, duration_s: float) -> tuple[cbuild.Artefacts, ctrace.Trace]:
    try:
        art = cbuild.build(("host", "opt", "blank"), build_dir=build_dir)
        cbuild.build_with_protocol("drive", build_dir=build_dir)
        tr = record_closed_loop(REPLAY_SCENARIO, duration_s)
        _write_if_changed(art.build_dir / "m4" / "trace_replay.c", cgen.render_trace_c(tr))
        bench = dataclasses.replace(tr, enc=tr.enc[:BENCH_TICKS], refs=tr.refs[:BENCH_TICKS])
        _write_if_changed(art.build_dir / "m4" / "trace_bench.c", cgen.render_trace_c(bench))
        return cbuild.build(("m4", "m4stack"), build_dir=build_dir), tr
    except (cbuild.FirmwareBuildError, OSError) as exc:
        raise FirmwareError(str(exc)) from exc


def _runner_matches(exe: Path, tr: ctrace.Trace, want: list[ctrace.TickOut]) -> bool:
    """The host trace runner exe over tr: exit 0 and every tick's outputs equal to want."""
    res = subprocess.run([str(exe)], input=ctrace.render_text(tr), capture_output=True, text=True, check=False,
                         timeout=600)
    return res.returncode == 0 and ctrace.parse_runner_output(res.stdout) == want


def _m4_replay_at(level: str, tr: ctrace.Trace, build_dir: Path | None) -> bool:
    """The replay image built at -O<level> in its own tree (BUILD/m4-<level>): QEMU says
    every tick of tr matched."""
    root = cbuild.artefacts(build_dir).build_dir / f"m4-{level}"
    _write_if_changed(root / "m4" / "trace_replay.c", cgen.render_trace_c(tr))
    elf = root / "m4" / "fm_m4_replay.elf"
    try:
        cbuild.build((str(elf), f"M4OPT=-{level}"), build_dir=root)
        rc, text = m4bench.run_replay(elf)
    except (cbuild.FirmwareBuildError, m4bench.M4Error) as exc:
        raise FirmwareError(str(exc)) from exc
    return rc == 0 and f"ticks {len(tr.enc)} mismatches 0" in text


def stack_figure(build_dir: Path | None, level: str) -> tuple[int, list[str]]:
    """Worst-case stack below (and with) fm_tick on the Cortex-M4 at -O<level>, and its chain."""
    root = cbuild.artefacts(build_dir)
    if level != "O2":
        root = cbuild.artefacts(root.build_dir / f"m4-{level}")
        try:
            cbuild.build(("m4stack", f"M4OPT=-{level}"), build_dir=root.build_dir)
        except cbuild.FirmwareBuildError as exc:
            raise FirmwareError(str(exc)) from exc
    try:
        path = worst_path(sorted((root.build_dir / "m4" / "stack").glob("*.ci")), STACK_ROOT)
    except StackError as exc:
        raise FirmwareError(str(exc)) from exc
    return path.bytes, [f"{fn} {b}" for fn, b in path.chain]


def build_checks(tr: ctrace.Trace, art: cbuild.Artefacts, build_dir: Path | None) -> dict[str, Any]:
    """opt_levels_bit_exact, sanitizers_clean, the stack and the drive kit's sizes."""
    traces = [(tr, ctrace.model_outputs(tr)), (ext := ctrace.extreme_trace(), ctrace.model_outputs(ext))]
    out: dict[str, Any] = {"opt_levels_checked": list(OPT_LEVELS)}
    good = []
    for level in OPT_LEVELS:
        host = all(_runner_matches(art.host_replay_at(level), t, w) for t, w in traces)
        if host and _m4_replay_at(level, tr, build_dir):
            good.append(level)
    out["opt_levels_bit_exact"] = good
    out["sanitizers_clean"] = all(_runner_matches(art.host_replay_san, t, w) for t, w in traces)
    out["inner_tick_stack_bytes"], out["inner_tick_stack_chain"] = stack_figure(build_dir, "O2")
    out["inner_tick_stack_bytes_o0"], _ = stack_figure(build_dir, "O0")
    try:
        kit = m4bench.elf_sizes(art.build_dir / "m4" / "ddmr_drive.o")["text"]
        e2e = m4bench.elf_sizes(art.build_dir / "m4" / "ddmr_e2e.o")["text"]
    except m4bench.M4Error as exc:
        raise FirmwareError(str(exc)) from exc
    out["drive_kit_m4_text_bytes"] = kit
    out["drive_e2e_m4_text_bytes"] = e2e
    return out


def build_port(build_dir: Path | None = None) -> Path:
    """`make stm32f405` against the board bundle at cbuild.STM32_BITRATE_BPS (the example
    drive port's export directory, exported only where changed); the port's build dir."""
    from protocol.export import export_if_changed

    art = cbuild.artefacts(build_dir)
    proto = art.build_dir / f"protocol-{cbuild.STM32_BITRATE_BPS // 1000}k"
    try:
        with cbuild._build_lock(art.build_dir):  # the export and make in one turn (reentrant)
            export_if_changed(proto, bitrate_bps=cbuild.STM32_BITRATE_BPS)
            cbuild.build((PORT_BOARD, f"PROTO={proto}"), build_dir=build_dir)
    except (cbuild.FirmwareBuildError, OSError) as exc:
        raise FirmwareError(str(exc)) from exc
    return art.build_dir / PORT_BOARD


def port_helper_graph(elf: Path, ci: list[Path]) -> Path:
    """The libgcc helpers the image links (the reference stream's int64 divisions:
    `__aeabi_ldivmod`, `__udivmoddi4`) as a .ci of their own beside it (firmware.stack.
    helper_graph, from the image's disassembly): GCC's .ci files of its link (ci) name them
    but give no frame."""
    out = elf.with_suffix(".helpers.ci")
    try:
        dis = subprocess.run(["arm-none-eabi-objdump", "-d", str(elf)], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        raise FirmwareError(f"arm-none-eabi-objdump -d {elf}: {exc}") from exc
    frames, _ = load_graph(ci)
    out.write_text(helper_graph(dis, named=tuple(sorted(n for n, f in frames.items() if f is None))))
    return out


def port_stack_figure(port_dir: Path) -> tuple[int, list[str]]:
    """Worst-case stack of the port's real link: the deepest thread-mode chain plus, per
    priority level, its deepest handler chain and an exception frame (each level can
    pre-empt the one below once); the .ci files of exactly the linked objects."""
    ci = [p for p in sorted(port_dir.glob("*.ci")) if not p.name.endswith(".helpers.ci")]
    ci.append(port_helper_graph(port_dir / f"ctrl_{PORT_BOARD}.elf", ci))
    try:
        thread = worst_path(ci, PORT_THREAD_ROOT)
        total = thread.bytes
        parts = [f"{PORT_THREAD_ROOT} {thread.bytes}"]
        for level in PORT_LEVELS:
            deepest = max((worst_path(ci, h) for h in level), key=lambda p: p.bytes)
            total += deepest.bytes + PORT_EXCEPTION_FRAME_BYTES
            parts.append(f"{deepest.root} {deepest.bytes} + {PORT_EXCEPTION_FRAME_BYTES}")
    except StackError as exc:
        raise FirmwareError(str(exc)) from exc
    return total, parts


def run_port_qemu(elf: Path, *, timeout: float = PORT_QEMU_TIMEOUT_S) -> tuple[int, dict[str, int], str]:
    """The port's QEMU image on netduinoplus2 (instruction-counted virtual time):
    exit status, the fields of its `f405 ...` line (name -> int), the whole output."""
    cmd = ["qemu-system-arm", "-M", "netduinoplus2", "-display", "none", "-serial", "none", "-monitor", "none",
           "-semihosting-config", "enable=on,target=native", "-icount", "shift=0,sleep=off", "-kernel", str(elf)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise FirmwareError(f"{' '.join(cmd)}: {exc}") from exc
    text = res.stdout + res.stderr
    fields: dict[str, int] = {}
    for line in text.splitlines():
        words = line.split()
        if words[:1] == ["f405"] or words[:1] == ["hang"]:
            for name, value in zip(words[1::2], words[2::2], strict=False):
                fields[name] = int(value, 0)
    return res.returncode, fields, text


def port_figures(build_dir: Path | None = None) -> dict[str, Any]:
    """The port_* keys: sizes and symbols of the real image, its worst-case stack, the QEMU run
    (the build and every read of it in one turn of the build lock: a concurrent rebuild of the
    shared build dir cannot mix two builds' figures)."""
    with cbuild._build_lock(cbuild.artefacts(build_dir).build_dir):
        port_dir = build_port(build_dir)
        elf = port_dir / f"ctrl_{PORT_BOARD}.elf"
        try:
            sizes = m4bench.elf_sizes(elf)
            names = m4bench.symbols(elf)
        except m4bench.M4Error as exc:
            raise FirmwareError(str(exc)) from exc
        stack, chain = port_stack_figure(port_dir)
        rc, fields, text = run_port_qemu(port_dir / "qemu" / f"ctrl_{PORT_BOARD}_qemu.elf")
    if rc != 0 or "ticks" not in fields:
        raise FirmwareError(f"the {PORT_BOARD} QEMU image failed (exit {rc}): {text.strip()[-300:]}")
    out: dict[str, Any] = {"port_board": PORT_BOARD, "port_text_bytes": sizes["text"],
                           "port_data_bytes": sizes["data"], "port_bss_bytes": sizes["bss"],
                           "port_flash_bytes": sizes["text"] + sizes["data"],
                           "port_ram_bytes": sizes["data"] + sizes["bss"], "port_stack_bytes": stack,
                           "port_stack_chain": chain}
    out["port_ram_bytes_with_stack"] = out["port_ram_bytes"] + stack
    out["port_float_symbols"] = len(m4bench.float_symbols(names))
    out["port_heap_symbols"] = len(m4bench.heap_symbols(names))
    out["port_qemu_ticks"] = fields["ticks"]
    out["port_qemu_steps"] = fields["steps"]
    out["port_qemu_overruns"] = fields["overruns"]
    out["port_qemu_feeds"] = fields["feeds"]
    out["port_qemu_stack_bytes"] = fields["stack"]
    return out


EVA_KEYS = ("eva_alarms", "eva_unproven", "eva_coverage_pct", "eva_ticks", "eva_precision", "eva_alarms_by_target",
            "eva_coverage_pct_by_target")
MISRA_KEYS = ("misra_findings", "misra_deviated_findings", "misra_deviation_entries", "misra_stale_deviations")


def eva_figures() -> dict[str, Any]:
    """Eva over each target (the controller's ticks, the parameter service, the drive kit's
    receive/transmit path), two at a time; eva_alarms is their sum, eva_unproven the
    distinct properties assumed, eva_coverage_pct / eva_ticks / eva_precision the core's."""
    from concurrent.futures import ThreadPoolExecutor

    from firmware import eva

    try:
        with ThreadPoolExecutor(max_workers=2) as pool:
            res = dict(zip(eva.TARGETS, pool.map(lambda t: eva.run_eva(target=t), eva.TARGETS), strict=True))
    except eva.EvaError as exc:
        raise FirmwareError(str(exc)) from exc
    core = res["core"]
    return {"eva_alarms": sum(r.alarms for r in res.values()),
            "eva_unproven": len({u.split(": ", 1)[-1] for r in res.values() for u in r.unproven}),
            "eva_coverage_pct": core.coverage_pct, "eva_ticks": core.ticks, "eva_precision": core.precision,
            "eva_alarms_by_target": {t: r.alarms for t, r in res.items()},
            "eva_coverage_pct_by_target": {t: round(r.coverage_pct, 1) for t, r in res.items()}}


def misra_figures() -> dict[str, Any]:
    from firmware import misra

    try:
        res = misra.run_misra()
    except misra.MisraError as exc:
        raise FirmwareError(str(exc)) from exc
    devs = misra.load_deviations(misra.DEVIATIONS)
    return {"misra_findings": res.findings, "misra_deviated_findings": res.suppressed,
            "misra_deviation_entries": len(devs), "misra_stale_deviations": len(misra.stale_deviations(res, devs))}


def _mean(xs: list[int]) -> float:
    return sum(xs) / len(xs)


def preset_bench_costs(preset: str, build_dir: Path | None = None) -> list[m4bench.TickCost]:
    """The bench image's tick costs with REPLAY_SCENARIO under another `[gains] preset`
    (its own build tree, BUILD/m4-<preset>, so the main images stay as they are)."""
    from sim.scenario import load_scenario
    from verify.results import preset_file

    root = cbuild.artefacts(build_dir).build_dir / f"m4-{preset}"
    with tempfile.TemporaryDirectory(prefix="ddmr-bench-") as tmp:
        src = preset_file(REPLAY_SCENARIO, preset, Path(tmp))
        tr = record_closed_loop(str(src), (BENCH_TICKS + 10) / load_scenario(REPLAY_SCENARIO).rates.inner_hz)
    bench = dataclasses.replace(tr, enc=tr.enc[:BENCH_TICKS], refs=tr.refs[:BENCH_TICKS])
    for name in ("trace_replay.c", "trace_bench.c"):
        _write_if_changed(root / "m4" / name, cgen.render_trace_c(bench))
    try:
        art = cbuild.build(("m4",), build_dir=root)
    except cbuild.FirmwareBuildError as exc:
        raise FirmwareError(str(exc)) from exc
    return m4bench.tick_costs(art.m4_bench_elf)


def firmware_report(build_dir: Path | None = None, *, duration_s: float = DURATION_S,
                    proofs: bool = True) -> dict[str, Any]:
    """Every figure of `ddmr firmware report` (closed loops and the replay of duration_s;
    with `proofs`, the MISRA record and Eva too)."""
    art, trace = _build_with_trace(build_dir, duration_s)
    out: dict[str, Any] = {}
    ticks = mismatched = 0
    for name in SCENARIOS:
        lc = lockstep_closed_loop(name, duration_s)
        ticks += lc.ticks
        mismatched += lc.mismatched_ticks
    out["c_scenarios"] = list(SCENARIOS)
    out["c_ticks_compared"] = ticks
    out["c_mismatched_ticks"] = mismatched
    out["c_bit_exact"] = mismatched == 0 and ticks > 0
    from sim.scenario import load_scenario

    try:
        rc, text = m4bench.run_replay(art.m4_replay_elf)
        fields = text.split()
        n_m4 = int(fields[fields.index("ticks") + 1]) if "ticks" in fields else 0
        bad_m4 = int(fields[fields.index("mismatches") + 1]) if "mismatches" in fields else -1
        out["m4_replay_scenario"] = REPLAY_SCENARIO
        out["m4_ticks_compared"] = n_m4
        out["m4_mismatched_ticks"] = bad_m4
        out["m4_bit_exact"] = rc == 0 and bad_m4 == 0 and n_m4 == round(duration_s * load_scenario(REPLAY_SCENARIO).rates.inner_hz)
        sizes = m4bench.elf_sizes(art.m4_elf)
        names = m4bench.symbols(art.m4_elf)
        costs = m4bench.tick_costs(art.m4_bench_elf)
    except m4bench.M4Error as exc:
        raise FirmwareError(str(exc)) from exc
    out["m4_text_bytes"] = sizes["text"]
    out["m4_data_bytes"] = sizes["data"]
    out["m4_bss_bytes"] = sizes["bss"]
    out["m4_flash_bytes"] = sizes["text"] + sizes["data"]
    out["m4_ram_bytes"] = sizes["data"] + sizes["bss"]
    # deepest stack below main's frame in the replay (fm_tick and the harness's own calls)
    stack = int(fields[fields.index("stack") + 1]) if "stack" in fields else -1
    out["m4_stack_bytes"] = stack
    out["m4_ram_bytes_with_stack"] = out["m4_ram_bytes"] + max(stack, 0)
    out["m4_float_symbols"] = len(m4bench.float_symbols(names))
    out["m4_heap_symbols"] = len(m4bench.heap_symbols(names))

    rates = load_scenario(REPLAY_SCENARIO).rates
    n = rates.inner_hz // rates.outer_hz
    inner, outer = m4bench.split_ticks(costs, n)
    ii = [c.instructions for c in inner]
    ic = [c.cycles for c in inner]
    oi = [c.instructions for c in outer]
    oc = [c.cycles for c in outer]
    out["m4_bench_ticks"] = len(inner) + len(outer)
    out["m4_inner_step_instructions"] = max(ii)
    out["m4_inner_step_instructions_mean"] = round(_mean(ii), 1)
    out["m4_inner_step_cycles_est"] = max(ic)
    out["m4_inner_step_cycles_est_mean"] = round(_mean(ic), 1)
    # The outer step is what an outer tick adds to an inner tick (the kinematic law).
    out["m4_outer_tick_instructions"] = max(oi)
    out["m4_outer_tick_cycles_est"] = max(oc)
    out["m4_outer_step_instructions"] = round(_mean(oi) - _mean(ii), 1)
    out["m4_outer_step_cycles_est"] = round(_mean(oc) - _mean(ic), 1)
    # where the cycles go: the worst inner tick and the mean inner tick, per function
    worst = max(inner, key=lambda c: c.cycles)
    out["m4_worst_inner_tick_cycles_by_function"] = dict(worst.by_function)
    out["m4_inner_tick_cycles_mean_by_function"] = m4bench.mean_by_function(inner)
    inner_per_s = rates.inner_hz - rates.outer_hz
    out["inner_hz"] = rates.inner_hz
    out["outer_hz"] = rates.outer_hz
    out["m4_cpu_share_168mhz"] = round((_mean(ic) * inner_per_s + _mean(oc) * rates.outer_hz) / CORE_HZ, 5)
    out["m4_cpu_share_168mhz_worst"] = round((max(ic) * inner_per_s + max(oc) * rates.outer_hz) / CORE_HZ, 5)
    try:
        qc = [c.cycles for c in m4bench.split_ticks(preset_bench_costs(BENCH_PRESET, build_dir), n)[0]]
    except m4bench.M4Error as exc:
        raise FirmwareError(str(exc)) from exc
    out["m4_bench_preset"] = BENCH_PRESET
    out["m4_inner_step_cycles_est_preset"] = max(qc)
    out["m4_inner_step_cycles_est_mean_preset"] = round(_mean(qc), 1)
    out.update(build_checks(trace, art, build_dir))
    out.update(port_figures(build_dir))
    if proofs:
        out.update(misra_figures())
        out.update(eva_figures())
    return out
