"""The controller board's port (firmware/port/stm32f405/): the real image built with
arm-none-eabi-gcc and read back (make's flags, float and heap symbols, the vector table,
sizes and worst-case stack against the budgets docs/FIRMWARE.md states), and its QEMU
netduinoplus2 images run (the STM32F405 SoC: core, NVIC and timers modelled, bxCAN, RCC,
IWDG and DWT not): ticks advance, the controller reaches RUNNING with the drive kit on the
simulated bus, the _busy image counts its overrun, the _hang image stops feeding the
watchdog, the host link's parameter service answers the simulated host (its results and
the committed set's signature against firmware_model.params), and the host's reference
stream drives the controller (samples taken, the state stream at the outer rate, the
controlled stop after the stream went silent, every output equal to the Python twin's for the
same feedback; no ENABLE without a stream: the _nostream image). Also: docs/PORTING.md names every function of ctrl_board.h, and the blank drive
port's critical section is PRIMASK save / restore on a Cortex-M and refused elsewhere."""

from __future__ import annotations

import itertools
import re
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

from firmware import cbuild, m4bench
from firmware.stack import worst_path
from firmware_model.config import PAPER_PARAMS, quantize_config
from firmware_model.controller import FmController
from firmware_model.params import (
    PARAM_IDS,
    PARAMS,
    ParamResult,
    config_from_words,
    config_to_words,
    params_crc,
)
from firmware_model.qtrig import q30_cos, q30_sin
from firmware_model.refstream import RefMode, RefStream, refstream_config
from verify import firmware_report as fr

REPO = Path(__file__).resolve().parents[2]
PORT_SRC = REPO / "firmware" / "port" / "stm32f405"
F405_FLAGS = "-mcpu=cortex-m4 -mthumb -mfloat-abi=soft -O2 -ffreestanding"
WARN = "-std=c99 -pedantic -Wall -Wextra -Wconversion -Wsign-conversion -Wshadow -Werror"
# a VFP / FPU instruction in the disassembly (vmov, vadd.f32, vldr, vpush, ...)
VFP_INSN = re.compile(r"^\s*[0-9a-f]+:\s+(?:[0-9a-f]{4}\s?){1,2}\s+v[a-z]+", re.MULTILINE)
REAL_OBJS = ("fm_qsqrt.o", "fm_qfal.o", "fm_qtrig.o", "fm_sin_table.o", "fm_controller.o", "fm_params.o", "fm_refstream.o",
             "fm_config_paper.o", "ddmr.o", "ddmr_e2e.o", "ctrl_app.o", "board_stm32f405.o", "can_bxcan.o",
             "startup_stm32f405.o", "mini_libc.o")
QEMU_OWN = ("ctrl_app", "board_stm32f405", "startup_stm32f405", "ddmr_drive", "semihost", "qemu_sim")
IRQ_CAN1_TX, IRQ_CAN1_RX0, IRQ_TIM2, IRQ_TIM3, IRQ_COUNT = 19, 20, 28, 29, 82
EXC = {2: "NMI_Handler", 3: "HardFault_Handler", 4: "fault_handler", 5: "fault_handler", 6: "fault_handler",
       11: "fault_handler", 12: "fault_handler", 14: "fault_handler", 15: "fault_handler"}
RESERVED_SLOTS = (7, 8, 9, 10, 13)
DRIVE_RUNNING, CTRL_RUNNING = 2, 1  # DriveStatus / ControllerHeartbeat state values
QEMU_TICKS, SPECIAL_TICK = 3000, 700  # qemu_sim.c's run and the Makefile's _busy / _hang tick
# qemu_sim.c's host: k1_q21 := 2.0, k2_q21 := 4.0 (Q21) staged, d_q30 := 2^30 + 1 refused
HOST_WRITES = {"k1_q21": 2 << 21, "k2_q21": 4 << 21}
HOST_OUT_OF_RANGE = ("d_q30", (1 << 30) + 1)
# qemu_sim.c's reference: samples for outer ticks 0 .. 119 (a straight line at 0.2 m/s, from
# tick 60 an arc at 0.5 rad/s), then 10 VelocitySetpoints (150 mm/s, 0), then silence
REF_J_END, REF_ARC_J, REF_V, REF_STEP_Q20, REF_W, REF_TH_STEP = 120, 60, 3355443, 2097, 8388608, 3417875
REF_SETPOINTS, REF_SET_V = 10, 150
VEL_TIMEOUT = 50  # outer ticks without a setpoint (firmware_model.refstream: VELOCITY -> STOPPING)


@pytest.fixture(scope="module")
def port(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The port's build, copied under the build lock: another worker's or engineer's rebuild
    of the shared build dir cannot change the files while these tests read them."""
    built = fr.build_port()
    snap = tmp_path_factory.mktemp("f405")
    proto = f"protocol-{cbuild.STM32_BITRATE_BPS // 1000}k"
    with cbuild._build_lock(built.parent):
        built = fr.build_port()  # up to date, and nothing rebuilds until the copy is taken
        shutil.copytree(built, snap / built.name)
        shutil.copytree(built.parent / proto, snap / proto)
    return snap / built.name


@pytest.fixture(scope="module")
def runs(port: Path) -> dict[str, tuple[int, dict[str, int], str]]:
    return {v: fr.run_port_qemu(port / "qemu" / f"ctrl_stm32f405_qemu{v}.elf", timeout=60.0)
            for v in ("", "_busy", "_hang", "_nostream")}


def _run(*cmd: str | Path, check: bool = True) -> str:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, check=check).stdout


def _symbols(elf: Path) -> dict[str, int]:
    out = {}
    for line in _run("arm-none-eabi-nm", elf).splitlines():
        parts = line.split()
        if len(parts) == 3:
            out[parts[2]] = int(parts[0], 16)
    return out


def _float_or_heap(obj: Path) -> list[str]:
    names = m4bench.symbols(obj)
    bad = m4bench.float_symbols(names) + m4bench.heap_symbols(names)
    bad += [m.group(0).split()[-1] for m in VFP_INSN.finditer(_run("arm-none-eabi-objdump", "-d", obj))]
    return bad


def _vectors(elf: Path, tmp: Path) -> tuple[int, ...]:
    raw = tmp / f"{elf.stem}.vectors.bin"
    _run("arm-none-eabi-objcopy", "-O", "binary", "-j", ".isr_vector", elf, raw)
    data = raw.read_bytes()
    return struct.unpack(f"<{len(data) // 4}I", data)


def _budgets() -> dict[str, int]:
    """The budgets docs/FIRMWARE.md states for the port (its "Budgets (checked ...)" line)."""
    doc = (REPO / "docs" / "FIRMWARE.md").read_text(encoding="utf-8")
    m = re.search(r"Budgets \(checked by tests/firmware/test_stm32f405_port\.py\): flash <= ([\d,]+) B, "
                  r"RAM <= ([\d,]+) B, worst-case stack <= ([\d,]+) B", doc)
    assert m is not None, "docs/FIRMWARE.md lost the port's budget line"
    flash, ram, stack = (int(g.replace(",", "")) for g in m.groups())
    return {"flash": flash, "ram": ram, "stack": stack}


# --- the real image --------------------------------------------------------------------


def test_every_object_is_compiled_werror_with_the_m4_soft_float_flags(port: Path) -> None:
    """make's own command lines (a dry run of every rule): each arm-none-eabi-gcc compile has
    -Werror, the soft-float -O2 Cortex-M4 flags and the stack records; only the QEMU objects
    have F405_QEMU; the real link uses the port's linker script, no C library."""
    proto = port.parent / f"protocol-{cbuild.STM32_BITRATE_BPS // 1000}k"
    lines = _run("make", "--no-print-directory", "-n", "-B", "-C", cbuild.FIRMWARE_DIR,
                 f"BUILD={port.parent}", f"PROTO={proto}", "stm32f405").splitlines()
    compiles = [ln for ln in lines if ln.startswith("arm-none-eabi-gcc") and " -c " in ln]
    real = [ln for ln in compiles if "/qemu/" not in ln]
    assert sorted(Path(ln.split(" -o ")[1].split()[0]).name for ln in real) == sorted(REAL_OBJS)
    for ln in compiles:
        assert "-Werror" in ln and F405_FLAGS in ln and "-fstack-usage" in ln, ln
        assert ("-DF405_QEMU" in ln) == ("/qemu/" in ln), ln
        if not ln.split(" -o ")[1].split()[0].endswith("/ddmr.o"):  # cantools' C: its own warning set
            assert WARN in ln, ln
    links = [ln for ln in lines if ln.startswith("arm-none-eabi-gcc") and "ctrl_stm32f405.elf " in ln]
    assert len(links) == 1 and "-nostdlib" in links[0] and "-Tport/stm32f405/stm32f405.ld" in links[0]
    assert "qemu_sim" not in links[0] and "semihost" not in links[0] and "can_bxcan.o" in links[0]


def test_no_floating_point_and_no_heap(port: Path, tmp_path: Path) -> None:
    """No float or double helper, no FPU instruction and no allocator in any linked object or
    the image; the detector finds each kind in probes (soft-float helpers, VFP instructions)."""
    for name in (*REAL_OBJS, "ctrl_stm32f405.elf"):
        assert _float_or_heap(port / name) == [], name
    probe = tmp_path / "probe.c"
    probe.write_text("void *malloc(unsigned int n);\nfloat f(float a, float b) { return a * b; }\n"
                     "void *g(void) { return malloc(4u); }\n")
    _run("arm-none-eabi-gcc", *F405_FLAGS.split(), "-c", probe, "-o", tmp_path / "soft.o")
    _run("arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-O2", "-c",
         probe, "-o", tmp_path / "hard.o")
    soft, hard = _float_or_heap(tmp_path / "soft.o"), _float_or_heap(tmp_path / "hard.o")
    assert any(s.startswith("__aeabi_f") for s in soft) and "malloc" in soft, soft
    assert any(s.startswith("v") for s in hard), hard


def test_vector_table_has_the_handlers_at_their_slots(port: Path, tmp_path: Path) -> None:
    """The linked table at 0x08000000: the stack top (end of the 128 KB SRAM), Reset_Handler,
    NMI and HardFault to their handlers, the configurable faults and system handlers to
    fault_handler, CAN1_TX, CAN1_RX0 and TIM2 at 16 + 19, 20, 28, every other IRQ slot
    fault_handler: also IRQ 0 (WWDG), since the IWDG is no interrupt at all (it resets the
    part), so no watchdog handler belongs in the table. The QEMU image differs only in
    slot 16 + 29 (TIM3: its simulated drive)."""
    for elf, extra in ((port / "ctrl_stm32f405.elf", {}),
                       (port / "qemu" / "ctrl_stm32f405_qemu.elf", {IRQ_TIM3: "TIM3_IRQHandler"})):
        sym = _symbols(elf)
        words = _vectors(elf, tmp_path)
        assert len(words) == 16 + IRQ_COUNT, elf.name
        assert words[0] == sym["_estack"] == 0x2002_0000
        assert words[1] == sym["Reset_Handler"] | 1
        for slot, name in EXC.items():
            assert words[slot] == sym[name] | 1, (elf.name, slot)
        assert all(words[s] == 0 for s in RESERVED_SLOTS)
        special = {IRQ_CAN1_TX: "CAN1_TX_IRQHandler", IRQ_CAN1_RX0: "CAN1_RX0_IRQHandler",
                   IRQ_TIM2: "TIM2_IRQHandler", **extra}
        for irq in range(IRQ_COUNT):
            assert words[16 + irq] == sym[special.get(irq, "fault_handler")] | 1, (elf.name, irq, hex(words[16 + irq]))
        vma = int(_run("arm-none-eabi-objdump", "-h", elf).split(".isr_vector")[1].split()[2], 16)
        assert vma == 0x0800_0000


def test_image_stays_out_of_the_session_sectors_and_sizes_meet_the_budgets(port: Path) -> None:
    """Every loaded section below flash sector 10 (0x080C0000: the session counter's two
    sectors), RAM in the 128 KB SRAM; flash, RAM and the static worst-case stack within the
    budgets docs/FIRMWARE.md states; the stack below the linker script's 4 KB reserve."""
    elf = port / "ctrl_stm32f405.elf"
    budget = _budgets()
    sizes = m4bench.elf_sizes(elf)
    sections = re.findall(r"^\s*\[\s*\d+\] (\S+)\s+(PROGBITS|NOBITS)\s+\S+ \S+ \S+ \S+\s+(\S*A\S*)",
                          _run("arm-none-eabi-readelf", "-S", "-W", elf), re.M)
    alloc = {name: kind for name, kind, _ in sections}
    assert {".isr_vector", ".text", ".bss", ".noinit"} <= set(alloc), alloc
    for line in _run("arm-none-eabi-objdump", "-h", elf).splitlines():
        f = line.split()
        if len(f) >= 7 and f[0].isdigit() and f[1] in alloc:
            name, size, vma, lma = f[1], int(f[2], 16), int(f[3], 16), int(f[4], 16)
            if alloc[name] == "PROGBITS" and size:  # loaded from flash (.data's image too)
                assert 0x0800_0000 <= lma and lma + size <= 0x080C_0000, name
            if not 0x0800_0000 <= vma < 0x0810_0000:
                assert 0x2000_0000 <= vma and vma + size <= 0x2002_0000, name
    stack, chain = fr.port_stack_figure(port)
    print(sizes, stack, chain)
    assert sizes["text"] + sizes["data"] <= budget["flash"]
    assert sizes["data"] + sizes["bss"] <= budget["ram"]
    assert chain[0].startswith("Reset_Handler ") and chain[1].startswith("TIM2_IRQHandler ")
    assert stack <= budget["stack"] < 4096


def test_dwt_hook_is_in_the_real_image(port: Path) -> None:
    """The DWT->CYCCNT hook: ctrl_cycles (four words in RAM, named for a debugger) in the
    real image, and the cycle counter switched on in board_init (DEMCR.TRCENA, CYCCNTENA)."""
    nm = _run("arm-none-eabi-nm", "-S", port / "ctrl_stm32f405.elf")
    assert re.search(r"^2000[0-9a-f]{4} 00000010 B ctrl_cycles$", nm, re.M), nm
    src = (PORT_SRC / "board_stm32f405.c").read_text()
    init = src.split("uint32_t board_init(void)")[1].split("\n}\n")[0]
    assert "DEMCR_TRCENA" in init and "DWT_CTRL_CYCCNTENA" in init


# --- the QEMU images ---------------------------------------------------------------------


def test_qemu_run_reaches_running_with_the_drive_kit(runs: dict[str, tuple[int, dict[str, int], str]]) -> None:
    """3,000 ticks of TIM2 at 1 kHz: every tick fed the watchdog once, no overrun; the drive
    (the kit, on the simulated bus) enabled and RUNNING, the controller RUNNING, a step per
    accepted feedback with every 10th an outer one, the 40-period feedback outage seen as
    HOLD, one SAFE_STOP and catch-up steps; no frame refused or dropped; the DWT hook ran
    around every fm_tick (its cycles read 0: QEMU models no DWT); RCC and the flash
    interface unmodelled (HSE, PLL, FLASH bits), bxCAN replaced by the simulation."""
    rc, f, text = runs[""]
    assert rc == 0, text
    assert f["ticks"] == QEMU_TICKS and f["feeds"] == QEMU_TICKS and f["overruns"] == 0
    assert f["enabled"] == 1 and f["drive_state"] == DRIVE_RUNNING and f["ctrl_state"] == CTRL_RUNNING
    assert f["drive_faults"] == 0 and f["rx_rejected"] == 0 and f["rx_dropped"] == 0
    assert QEMU_TICKS * 9 // 10 < f["steps"] < QEMU_TICKS
    assert abs(f["outer"] - f["steps"] // 10) <= 1
    assert f["fb"] + f["catchup"] == f["steps"] and f["cmds"] >= f["fb"]
    assert f["holds"] == 22 and f["safe_stops"] == 1 and f["fb_timeouts"] == 40 and 0 < f["catchup"] < 16
    assert f["hook_calls"] == f["steps"] and f["hook_inner_max"] == f["hook_outer_max"] == f["cycles_max"] == 0
    assert f["init_err"] == 0x0B


def test_qemu_host_link_serves_the_parameter_set(runs: dict[str, tuple[int, dict[str, int], str]]) -> None:
    """The simulated host on the bus (qemu_sim.c): the controller said nothing on the host
    link before its hello, learnt one host session and answered each of its 7 requests with
    the result and value hil.param_service gives (READ the factory k1_q21, two WRITEs OK, the
    out-of-range WRITE refused and not staged, READ_STAGED, the COMMIT before the drive was up
    OK with the signature, the COMMIT while RUNNING NOT_DISABLED); the committed set's
    signature, in the controller's figures, the COMMIT answer and the last ControllerStatus,
    is the CRC-32 firmware_model.params computes of the factory words with the host's two
    writes (and not the factory set's); the run otherwise the one above (the drive RUNNING on
    the committed set)."""
    rc, f, text = runs[""]
    assert rc == 0, text
    words = config_to_words(quantize_config(PAPER_PARAMS))
    factory = params_crc(words)
    for name, value in HOST_WRITES.items():
        assert words[PARAM_IDS[name]] != value
        words[PARAM_IDS[name]] = value
    signature = params_crc(words)
    _, _, lo, hi = PARAMS[PARAM_IDS[HOST_OUT_OF_RANGE[0]]]
    assert not lo <= HOST_OUT_OF_RANGE[1] <= hi and signature != factory
    assert f["host_early"] == 0 and f["host_sessions"] == 1 and f["host_rx_rejected"] == 0 and f["rx_rejected"] == 0
    assert f["host_timeouts"] == 0 and f["host_steps"] == 7 and f["host_ok"] == 7 and f["host_bad"] == 0
    assert f["params_requests"] == 7 and f["params_writes"] == 2 and f["params_commits"] == 1 and f["params_refused"] == 2
    ok = (f["res_read_k1"], f["res_write_k1"], f["res_write_k2"], f["res_commit"])
    assert ok == (ParamResult.OK,) * 4
    assert f["res_write_oor"] == ParamResult.OUT_OF_RANGE and f["res_commit_running"] == ParamResult.NOT_DISABLED
    assert f["param_signature"] == f["commit_value"] == f["host_status_signature"] == signature
    assert f["cfg_err"] == f["host_status_cfg_err"] == 0
    assert f["host_status_frames"] >= (QEMU_TICKS - 100) // 100  # every 100 ms from the hello on
    assert f["enabled"] == 1 and f["ctrl_state"] == CTRL_RUNNING


def test_bxcan_filters_take_the_host_link(port: Path) -> None:
    """The acceptance filter's list entries are the six drive link IDs and the host link's
    HostSession, ParamRequest, RefSample and VelocitySetpoint (each once; bank 2's four
    entries are the last two twice), in three banks switched to list mode, 16-bit and active:
    the real image hears a host and its reference."""
    src = (PORT_SRC / "can_bxcan.c").read_text()
    init = src.split("uint32_t board_can_init(uint8_t node_id)")[1].split("\n}\n")[0]
    cmds = re.findall(r"list_entry\(node_id, DDMR_CMD_(\w+)\)", init)
    assert sorted(cmds) == sorted(["DRIVE_STATUS", "DRIVE_DIAGNOSTICS", "DRIVE_SESSION", "DRIVE_IDENTITY",
                                   "DRIVE_CONSTANTS", "ENCODER_FEEDBACK", "HOST_SESSION", "PARAM_REQUEST",
                                   "REF_SAMPLE", "VELOCITY_SETPOINT"]), cmds
    assert "CAN_FR1(2u) = ref_ids;" in init and "CAN_FR2(2u) = ref_ids;" in init
    for reg in ("CAN_FA1R &= ~7u", "CAN_FS1R &= ~7u", "CAN_FM1R |= 7u", "CAN_FFA1R &= ~7u", "CAN_FA1R |= 7u"):
        assert reg in init, reg


def test_qemu_stack_is_within_the_static_bound_of_its_image(port: Path, tmp_path: Path,
                                                            runs: dict[str, tuple[int, dict[str, int], str]]) -> None:
    """The painted stack of the QEMU run is below the static bound of the QEMU image itself:
    thread mode, then TIM2 (2), the CAN lines (1) and the simulated drive's TIM3 (0), each
    with an exception frame, from the .ci files of exactly that link. The drive kit calls its
    port through pointers (GCC's __indirect_call): here they are qemu_sim.c's three. Its one
    recursion (send_raw -> go_bus_off -> ... -> send_raw, MISRA 17.2 in the record) starts
    only when send returns BUS_OFF, which qemu_sim.c's drive_send never does: that edge is
    cut, and the test checks the premise."""
    ci = [p for p in sorted(port.glob("*.ci"))
          if p.stem not in QEMU_OWN and p.stem != "can_bxcan" and not p.name.endswith(".helpers.ci")]
    ci += [port / "qemu" / f"{n}.ci" for n in QEMU_OWN if n != "ddmr_drive"]
    src = (PORT_SRC / "qemu_sim.c").read_text()
    send = src.split("static int32_t drive_send(")[1].split("\n}\n")[0]
    assert "BUS_OFF" not in send and "return DDMR_PORT_SEND_OK;" in send
    kit = (port / "qemu" / "ddmr_drive.ci").read_text()
    cut = [ln for ln in kit.splitlines() if 'sourcename: "src/ddmr_drive.c:send_raw" targetname: "src/ddmr_drive.c:go_bus_off"' in ln]
    assert len(cut) == 1, cut
    (tmp_path / "ddmr_drive.ci").write_text(kit.replace(cut[0] + "\n", ""))
    ci.append(tmp_path / "ddmr_drive.ci")
    targets = re.findall(r"^    port\.\w+ = (\w+);", src, re.M)
    assert sorted(t for t in targets if t != "NULL") == ["drive_encoders", "drive_now", "drive_send"], targets
    edges = "".join(f'edge: {{ sourcename: "__indirect_call" targetname: "{t}" }}\n' for t in targets if t != "NULL")
    (tmp_path / "indirect.ci").write_text('graph: { title: "indirect"\n'
                                          'node: { title: "__indirect_call" label: "__indirect_call\\n0 bytes (static)" }\n'
                                          f"{edges}}}\n")
    ci.append(tmp_path / "indirect.ci")
    ci.append(fr.port_helper_graph(port / "qemu" / "ctrl_stm32f405_qemu.elf", ci))  # libgcc's int64 division
    total = worst_path(ci, "Reset_Handler").bytes
    for level in (("TIM2_IRQHandler",), ("CAN1_RX0_IRQHandler", "CAN1_TX_IRQHandler"), ("TIM3_IRQHandler",)):
        total += max(worst_path(ci, h).bytes for h in level) + fr.PORT_EXCEPTION_FRAME_BYTES
    painted = runs[""][1]["stack"]
    print("painted", painted, "static", total)
    assert 0 < painted <= total


def test_busy_tick_is_counted_as_an_overrun(runs: dict[str, tuple[int, dict[str, int], str]]) -> None:
    """Tick 700 outlasts its period (qemu_sim.c waits for the next update flag): exactly one
    overrun, and the run otherwise the same (every tick still completes and feeds)."""
    rc, f, text = runs["_busy"]
    assert rc == 0, text
    assert f["overruns"] == 1 and f["ticks"] == QEMU_TICKS and f["feeds"] == QEMU_TICKS
    assert f["enabled"] == 1 and f["ctrl_state"] == CTRL_RUNNING


def test_hung_tick_stops_the_watchdog_feed(runs: dict[str, tuple[int, dict[str, int], str]]) -> None:
    """Tick 700 never returns: the feeds stop at 699 (only a completed tick feeds) and the
    observer in the simulated drive's TIM3, above the tick, reports it (exit 3; on the part
    the IWDG resets it within 5 ms) instead of the end-of-run line."""
    rc, f, text = runs["_hang"]
    assert rc == 3, text
    assert f["tick"] == SPECIAL_TICK and f["feeds"] == SPECIAL_TICK - 1
    assert "f405 ticks" not in text


def test_report_port_keys(port: Path) -> None:
    """firmware_report's port part: the keys with the image's figures, the QEMU run's, and each
    key documented in docs/FIRMWARE.md."""
    rep = fr.port_figures()
    assert rep["port_board"] == "stm32f405"
    budget = _budgets()
    assert 0 < rep["port_text_bytes"] == rep["port_flash_bytes"] - rep["port_data_bytes"] <= budget["flash"]
    assert rep["port_ram_bytes"] == rep["port_data_bytes"] + rep["port_bss_bytes"] <= budget["ram"]
    assert rep["port_qemu_stack_bytes"] > 0 and rep["port_stack_bytes"] <= budget["stack"]
    assert rep["port_float_symbols"] == rep["port_heap_symbols"] == 0
    assert rep["port_qemu_ticks"] == rep["port_qemu_feeds"] == QEMU_TICKS and rep["port_qemu_overruns"] == 0
    assert rep["port_ram_bytes_with_stack"] == rep["port_ram_bytes"] + rep["port_stack_bytes"]
    doc = (REPO / "docs" / "FIRMWARE.md").read_text(encoding="utf-8")
    assert [k for k in rep if f"`{k}`" not in doc] == []


# --- the host's reference and the state stream (qemu_sim.c's host) ------------------------


def _host_samples() -> list[tuple[int, int, int, int, int]]:
    """The words qemu_sim.c's host sends for outer ticks 0 .. REF_J_END - 1 (part 2 as the
    wire's int32), built the way it builds them."""
    out: list[tuple[int, int, int, int, int]] = []
    x, y, th = 0, 0, 0
    for j in range(REF_J_END):
        out.append((x, y, th - (1 << 32) if th >> 31 else th, REF_V, REF_W if j >= REF_ARC_J else 0))
        x += (REF_STEP_Q20 * q30_cos(th)) >> 30
        y += (REF_STEP_Q20 * q30_sin(th)) >> 30
        if j >= REF_ARC_J:
            th = (th + REF_TH_STEP) & 0xFFFF_FFFF
    return out


def _trace(text: str) -> list[tuple[int, ...]]:
    """The step trace (ctrl_app.c's hook, qemu_sim.c's lines): ("s", er, el, ur, ul) or ("o",
    j, mode, x, y, th, v, w, er, el, ur, ul), the int32 words back as signed."""
    def s32(v: int) -> int:
        return v - (1 << 32) if v >> 31 else v

    out: list[tuple[int, ...]] = []
    for line in text.splitlines():
        w = line.split()
        if w[:1] == ["s"] and len(w) == 5:
            out.append((0, int(w[1]), int(w[2]), s32(int(w[3])), s32(int(w[4]))))
        elif w[:1] == ["o"] and len(w) == 12:
            j, mode, x, y, th, v, wr, er, el, ur, ul = (int(t) for t in w[1:])
            out.append((1, j, mode, s32(x), s32(y), th, s32(v), s32(wr), er, el, s32(ur), s32(ul)))
    return out


def test_qemu_reference_stream_is_taken_and_the_state_stream_goes_out(
        runs: dict[str, tuple[int, dict[str, int], str]]) -> None:
    """The host streams its 120 samples (600 RefSample frames) 8 outer ticks ahead of the
    state it hears, then 10 VelocitySetpoints: every frame passed the host link's E2E check
    into the stream, each sample was complete at its tick (120 taken, none missing, late or
    misnumbered: no state flagged extrapolated, StateWheels' ref_missing 0), tick 120 on in
    velocity mode. The state stream: four frames (StatePose, StateHeading, StateWheels,
    StateEso) per state tick, all through the host's E2E checks, the four with one counter and
    each tick's the last + 1; from outer tick 0, one a feedback that ran an outer tick (the
    outer rate: 10 periods apart, except across the 40-period feedback outage, where the
    catch-up runs two outer ticks on one feedback and the outer index skips the lost ones)."""
    rc, f, text = runs[""]
    assert rc == 0, text[-2000:]
    assert f["host_samples"] == f["ref_samples"] == REF_J_END and f["ref_parts"] == 5 * REF_J_END
    assert f["host_setpoints"] == f["ref_setpoints"] == REF_SETPOINTS
    assert f["ref_missing"] == f["ref_late"] == f["ref_bad_part"] == f["ref_ignored"] == f["ref_cfg_err"] == 0
    assert f["hs_extrap"] == f["hs_missing"] == 0 and f["hs_vel_j"] == REF_J_END
    assert f["rx_rejected"] == f["rx_dropped"] == f["host_rx_rejected"] == 0
    ticks = f["hs_ticks"]
    assert f["hs_pose"] == f["hs_heading"] == f["hs_wheels"] == f["hs_eso"] == ticks
    assert f["state_frames"] == 4 * ticks and f["hs_counter_bad"] == 0
    # StateEso's states: the controller and the drive RUNNING on (nearly) every state tick (the
    # first may come before the drive's RUNNING status), never a drive fault
    assert ticks - 2 <= f["hs_eso_running"] <= ticks and f["hs_eso_fault"] == 0
    assert f["outer"] - 2 <= ticks <= f["outer"] and ticks > 250
    assert f["hs_first_j"] == 0 and f["hs_last_j"] == f["ref_j_next"] - 1 and f["hs_index_back"] == 0
    assert f["hs_index_jumps"] <= 2 and f["hs_gap_off"] <= 2 and f["hs_gap_max"] < 60
    trace = _trace(text)
    assert len(trace) == f["steps"] and sum(t[0] for t in trace) == f["outer"]
    js = [t[1] for t in trace if t[0]]
    assert js[0] == 0 and all(b > a for a, b in itertools.pairwise(js))
    assert sum(b - a != 1 for a, b in itertools.pairwise(js)) == 1  # the outage's lost ticks


def test_qemu_controlled_stop_after_the_stream_went_silent(runs: dict[str, tuple[int, dict[str, int], str]]) -> None:
    """After the last VelocitySetpoint (sent after the state of outer tick host_set_last_j)
    the stream is silent: the controller's velocity timeout (more than 50 outer ticks
    without a setpoint) starts the controlled stop at outer tick host_set_last_j + 51 (one
    stop), the reference ramps (v_r down by 1 m/s^2, w_r by 2 rad/s^2 per outer period) to
    rest, then IDLE holds its pose to the end of the run; the drive stays enabled and the
    controller RUNNING throughout (not a brake)."""
    rc, f, text = runs[""]
    assert rc == 0, text[-2000:]
    assert f["ref_stops"] == 1 and f["hs_stop_j"] == f["host_set_last_j"] + VEL_TIMEOUT + 1
    assert f["hs_stop_j"] < f["hs_idle_j"] < f["hs_last_j"] and f["ref_mode"] == f["hs_mode"] == RefMode.IDLE
    outer = [t for t in _trace(text) if t[0]]
    stopping = [t for t in outer if t[2] == RefMode.STOPPING]
    assert stopping[0][1] == f["hs_stop_j"] and all(a[6] >= b[6] >= 0 for a, b in itertools.pairwise(stopping))
    idle = [t for t in outer if t[1] >= f["hs_idle_j"]]
    assert len(idle) > 10 and all(t[2] == RefMode.IDLE and t[3:8] == idle[0][3:8] and t[6] == t[7] == 0 for t in idle)
    assert f["enabled"] == 1 and f["drive_state"] == DRIVE_RUNNING and f["ctrl_state"] == CTRL_RUNNING


def _twin(trace: list[tuple[int, ...]], words: list[int], set_last_j: int) -> str | None:
    """The trace replayed through the Python twin on the set `words`: None when every step
    agrees, else where and how the first one differs."""
    cfg = config_from_words(words)
    ctl = FmController(cfg)
    rs = RefStream(refstream_config(cfg))
    rs.reset(0, 0, 0)
    samples = _host_samples()
    first = trace[0]
    if first[0] != 1 or first[1] != 0:
        return f"the first step is not outer tick 0: {first}"
    ctl.reset(x0_q20=0, y0_q20=0, th0_frac48=0, th0_turns=0, enc_r0=first[8], enc_l0=first[9])
    set_j: tuple[int, ...] = (REF_J_END, set_last_j + 1)
    for i, t in enumerate(trace):
        if bool(t[0]) != ctl.outer_due():
            return f"step {i}: outer {t[0]}, the twin's {ctl.outer_due()}"
        if t[0]:
            j = t[1]
            if j < REF_J_END:
                for part, value in enumerate(samples[j]):
                    if not rs.on_part(part, j % 32, value, j):
                        return f"step {i}: part {part} of tick {j} refused"
            if set_j and j >= set_j[0]:
                rs.on_velocity(REF_SET_V, 0)
                set_j = set_j[1:]
            ref = rs.next(j)
            if (int(rs.mode), *ref) != t[2:8]:
                return f"step {i}, outer tick {j}: reference {t[2:8]}, the twin's {(int(rs.mode), *ref)}"
            ctl.set_reference(*ref)
            er, el, ur, ul = t[8:]
        else:
            er, el, ur, ul = t[1:]
        ctl.step(er, el)
        if (ctl.u_r, ctl.u_l) != (ur, ul):
            return f"step {i}: u {(ur, ul)}, the twin's {(ctl.u_r, ctl.u_l)}"
    if set_j or rs.stops != 1 or rs.missing or rs.late:
        return f"the twin's stream: setpoints left {set_j}, stops {rs.stops}, missing {rs.missing}, late {rs.late}"
    return None


def test_qemu_outputs_equal_the_python_twin(runs: dict[str, tuple[int, dict[str, int], str]]) -> None:
    """Every step of the run (catch-up steps included) against the Python twin: the
    controller (firmware_model.controller.FmController on the committed set: the factory
    words with the host's two writes, reset on the first feedback's counts) fed the counts the
    image's steps took, and firmware_model.refstream.RefStream fed the host's 120 samples
    (each before its tick: all came early, none late) and its setpoints (the first before
    outer tick 120, the last before the first outer tick after the state it followed; the 8
    between only restart the timeout, which they keep below 50 ticks): the same outer ticks,
    the same reference (mode and the five words) at each, the same u_r, u_l (Q10.21) at each
    step, bit for bit. The counts come from the run (the twin sees the same feedback, not the
    same plant), and the outer tick index j of each outer step is the image's own (it
    follows the drive's sample clock across the outage). The comparison can fail: on the
    factory set (the gains the host did not push) the outputs differ."""
    rc, f, text = runs[""]
    assert rc == 0, text[-2000:]
    trace = _trace(text)
    assert len(trace) == f["steps"] > 2000
    factory = config_to_words(quantize_config(PAPER_PARAMS))
    words = list(factory)
    for name, value in HOST_WRITES.items():
        words[PARAM_IDS[name]] = value
    assert _twin(trace, words, f["host_set_last_j"]) is None
    miss = _twin(trace, factory, f["host_set_last_j"])
    assert miss is not None and ": u " in miss, miss


def test_qemu_drive_waits_for_the_host_stream(runs: dict[str, tuple[int, dict[str, int], str]]) -> None:
    """The enable gate: the _nostream image's host does everything but stream a reference
    (hello, the parameter script, its commit): the drive comes up READY and is never enabled
    (no step ran, no command, no state frame), the stream IDLE with nothing taken; the
    parameter service answered as in the full run (its COMMIT while RUNNING never sent)."""
    rc, f, text = runs["_nostream"]
    assert rc == 0, text[-2000:]
    assert f["ticks"] == f["feeds"] == QEMU_TICKS and f["overruns"] == 0
    assert f["drive_state"] == 1 and f["enabled"] == 0 and f["ctrl_state"] == 0  # READY, INIT
    assert f["steps"] == f["cmds"] == f["state_frames"] == f["hs_ticks"] == 0
    assert f["ref_parts"] == f["ref_setpoints"] == f["ref_samples"] == 0 and f["ref_mode"] == RefMode.IDLE
    assert f["params_commits"] == 1 and f["host_steps"] == 6 and f["host_bad"] == 0


def test_compiled_in_reference_build_has_no_stream(port: Path, tmp_path: Path) -> None:
    """ctrl_app.c built with APP_REFERENCE_HOST=0 (the compiled-in reference) compiles at
    the port's flags and warnings and calls no fm_ref_ / fm_refstream_ function (RefSample
    and VelocitySetpoint are then checked, counted in ref_ignored and dropped); the default
    build calls fm_ref_next, fm_ref_part, fm_ref_velocity."""
    proto = port.parent / f"protocol-{cbuild.STM32_BITRATE_BPS // 1000}k"
    fw = REPO / "firmware"
    inc = [f"-I{fw / 'include'}", f"-I{proto}", f"-I{PORT_SRC}", f"-I{PORT_SRC / 'libc'}",
           f"-I{fw / 'port' / 'mps2-an386'}"]
    undef = {}
    for host in (0, 1):
        obj = tmp_path / f"ctrl_app_{host}.o"
        res = subprocess.run(["arm-none-eabi-gcc", *WARN.split(), *inc, *F405_FLAGS.split(), "-fno-common",
                              f"-DAPP_REFERENCE_HOST={host}", "-c", str(PORT_SRC / "ctrl_app.c"), "-o", str(obj)],
                             capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        undef[host] = {ln.split()[-1] for ln in _run("arm-none-eabi-nm", "-u", obj).splitlines()}
    assert not [n for n in undef[0] if n.startswith(("fm_ref_", "fm_refstream_"))], undef[0]
    assert {"fm_ref_next", "fm_ref_part", "fm_ref_velocity", "fm_ref_has_sample"} <= undef[1], undef[1]


# --- the documents -----------------------------------------------------------------------


def _declared(header: Path) -> list[str]:
    text = re.sub(r"/\*.*?\*/", "", header.read_text(), flags=re.S)
    return re.findall(r"^(?!typedef)[a-z][\w ]*?[\s*](\w+)\([^;{()]*\);", text, re.M)


def test_porting_doc_names_every_board_function() -> None:
    """docs/PORTING.md names every function ctrl_board.h declares (and board_can.h's), so the
    document cannot drift from the interface; the priorities it gives are the board's."""
    names = _declared(PORT_SRC / "ctrl_board.h") + _declared(PORT_SRC / "board_can.h")
    assert len(names) >= 20 and "board_watchdog_feed" in names and "ctrl_app_tick" in names, names
    doc = (REPO / "docs" / "PORTING.md").read_text(encoding="utf-8")
    assert [n for n in names if f"`{n}`" not in doc] == []
    board = (PORT_SRC / "board_stm32f405.c").read_text()
    prio = {k: int(v) for k, v in re.findall(r"#define PRIO_(\w+) (\d+)u", board)}
    assert prio == {"CAN": 1, "TICK": 2}
    assert f"| `TIM2_IRQHandler` | 28 | {prio['TICK']} |" in doc
    assert f"| `CAN1_RX0_IRQHandler` | 20 | {prio['CAN']} |" in doc
    assert f"| `CAN1_TX_IRQHandler` | 19 | {prio['CAN']} |" in doc


# --- the blank drive port's critical section ----------------------------------------------

BLANK = REPO / "firmware" / "port" / "blank" / "ddmr_drive_port_blank.c"


def _compile_blank(proto: Path, cc: str, flags: list[str], out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([cc, *WARN.split(), *flags, f"-I{REPO / 'firmware' / 'include'}", f"-I{proto}", "-c",
                           str(BLANK), "-o", str(out)], capture_output=True, text=True)


def test_blank_port_critical_section_is_primask_on_cortex_m(port: Path, tmp_path: Path) -> None:
    """On a Cortex-M (v7-M and v6-M) the main loop's snapshot saves PRIMASK, masks (cpsid i),
    reads, and writes PRIMASK back as it was (no bare cpsie: nesting keeps working); the host
    build compiles with the no-op; a freestanding non-Arm target stops at the #error."""
    proto = port.parent / f"protocol-{cbuild.STM32_BITRATE_BPS // 1000}k"
    for cpu in ("cortex-m4", "cortex-m0"):
        obj = tmp_path / f"{cpu}.o"
        res = _compile_blank(proto, "arm-none-eabi-gcc", [f"-mcpu={cpu}", "-mthumb", "-ffreestanding", "-O2"], obj)
        assert res.returncode == 0, res.stderr
        dis = _run("arm-none-eabi-objdump", "-d", obj).split("<board_drive_snapshot>:")[1].split("\n\n")[0]
        ops = [ln.split("\t")[2].strip() for ln in dis.splitlines() if ln.count("\t") >= 2]
        assert ops[0] == "mrs" and ops[1] == "cpsid" and "msr" in ops and "cpsie" not in ops, (cpu, ops)
        assert ops[ops.index("bx") - 1] == "msr", (cpu, ops)  # the restore, then the return
    assert _compile_blank(proto, "gcc", ["-O2"], tmp_path / "host.o").returncode == 0
    res = _compile_blank(proto, "gcc", ["-ffreestanding", "-O2"], tmp_path / "other.o")
    assert res.returncode != 0 and "board_irq_save / board_irq_restore" in res.stderr
