"""The example drive port (firmware/port/stm32g431/, firmware/port/conformance/): the
STM32G431 image built with arm-none-eabi-gcc for the Cortex-M4F, read back (flags, float and
heap symbols, sizes against docs/FIRMWARE.md, the vector table), and the host build of the
same drive app run as a process on the board link: a Unix hub for CAN, a minimal plant-link
server here, the project's E2E code as the controller."""

from __future__ import annotations

import contextlib
import os
import re
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from firmware import cbuild
from hil.unixbus import HubThread, UnixHubBus
from protocol.codec import (
    PROTOCOL_VERSION,
    ClearRefusal,
    CmdId,
    ControllerHeartbeat,
    DriveControl,
    DriveRequest,
    DriveSession,
    DriveState,
    DriveStatus,
    EncoderFeedback,
    FaultFlag,
    WheelVoltageCmd,
    encode,
    encode_controller_heartbeat,
    encode_drive_control,
    encode_wheel_voltage_cmd,
    frame_id,
)
from protocol.e2e import E2EReceiver

REPO = Path(__file__).resolve().parents[2]
NODE = 1
DRIVE_SESSION = 0x5A00_0101
CTRL_SESSION = 0x3300_0001
PERIOD_US = 1000
STEP_R, STEP_L = 7, -5  # encoder counts the test's plant advances per period
B_PACKET = struct.Struct("<cBI")
P_PACKET = struct.Struct("<cIhh")
E_PACKET = struct.Struct("<cIIHBBBB")
M4F_FLAGS = "-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os"
FLOAT_OR_HEAP = ("__aeabi_f", "__aeabi_d", "malloc", "free", "calloc", "realloc", "_sbrk")
# a VFP / FPU instruction in the disassembly (vmov, vadd.f32, vldr, vpush, ...)
VFP_INSN = re.compile(r"^\s*[0-9a-f]+:\s+(?:[0-9a-f]{4}\s?){1,2}\s+v[a-z]+", re.MULTILINE)
KIT_OBJS = ("ddmr_drive.o", "ddmr_e2e.o")
APP_OBJS = ("drive_app.o",)
BOARD_OBJS = ("board_stm32g431.o", "startup_stm32g431.o", "mini_libc.o")
IRQ_FDCAN1_IT0, IRQ_FDCAN1_IT1, IRQ_TIM6_DAC, IRQ_COUNT = 21, 22, 54, 102


@pytest.fixture(scope="module")
def art() -> cbuild.Artefacts:
    return cbuild.build_stm32_port()


def _run(*cmd: str | Path) -> str:
    return subprocess.run([str(c) for c in cmd], capture_output=True, text=True, check=True).stdout


def _size(path: Path) -> tuple[int, int, int]:
    text, data, bss = _run("arm-none-eabi-size", path).splitlines()[1].split()[:3]
    return int(text), int(data), int(bss)


def _sum(art: cbuild.Artefacts, names: tuple[str, ...]) -> tuple[int, int, int]:
    sizes = [_size(art.stm32_dir / n) for n in names]
    return sum(s[0] for s in sizes), sum(s[1] for s in sizes), sum(s[2] for s in sizes)


def _symbols(path: Path) -> dict[str, int]:
    out = {}
    for line in _run("arm-none-eabi-nm", path).splitlines():
        parts = line.split()
        if len(parts) == 3:
            out[parts[2]] = int(parts[0], 16)
    return out


def _float_or_heap(obj: Path) -> list[str]:
    """What in an object or image uses floating point or a heap: helper symbols (defined or
    undefined) and FPU instructions."""
    names = [line.split()[-1] for line in _run("arm-none-eabi-nm", obj).splitlines() if line.strip()]
    bad = [n for n in names if n.startswith(FLOAT_OR_HEAP)]
    bad += [m.group(0).split()[-1] for m in VFP_INSN.finditer(_run("arm-none-eabi-objdump", "-d", obj))]
    return bad


# --- the image -----------------------------------------------------------------------


def test_every_object_is_compiled_werror_with_the_m4f_flags(art: cbuild.Artefacts) -> None:
    """make's own command lines (a dry run of every rule): each arm-none-eabi-gcc compile
    has -Werror and the Cortex-M4F hard-float -Os flags, the host build -Werror with gcc."""
    proto = art.build_dir / f"protocol-{cbuild.STM32_BITRATE_BPS // 1000}k"
    lines = _run("make", "--no-print-directory", "-n", "-B", "-C", cbuild.FIRMWARE_DIR, f"BUILD={art.build_dir}",
                 f"PROTO={proto}", "CC=gcc", "stm32g431", "conformance").splitlines()
    compiles = [ln for ln in lines if ln.startswith("arm-none-eabi-gcc") and " -c " in ln]
    assert len(compiles) == len(KIT_OBJS + APP_OBJS + BOARD_OBJS)
    for ln in compiles:
        assert "-Werror" in ln and M4F_FLAGS in ln and "-std=c99 -pedantic" in ln, ln
    host = [ln for ln in lines if ln.startswith("gcc") and "ddmr_board_host" in ln]
    assert len(host) == 1 and "-Werror" in host[0] and "drive_app.c" in host[0], host


def test_no_floating_point_and_no_heap(art: cbuild.Artefacts, tmp_path: Path) -> None:
    """No float or double helper, no FPU instruction and no allocator in the kit, the app,
    the hardware layer or the linked image. The detector itself finds both kinds in a probe
    built with the same flags (single precision: FPU instructions; double: __aeabi_d*)."""
    for name in (*KIT_OBJS, *APP_OBJS, *BOARD_OBJS, art.stm32_elf.name):
        assert _float_or_heap(art.stm32_dir / name) == [], name
    probe = tmp_path / "probe.c"
    probe.write_text("float f(float a, float b) { return a * b; }\ndouble g(double a) { return a * 3.0; }\n")
    _run("arm-none-eabi-gcc", *M4F_FLAGS.split(), "-c", probe, "-o", tmp_path / "probe.o")
    found = _float_or_heap(tmp_path / "probe.o")
    assert any(s.startswith("__aeabi_d") for s in found) and any(s.startswith("v") for s in found), found


def test_vector_table_has_the_handlers_at_their_slots(art: cbuild.Artefacts, tmp_path: Path) -> None:
    """The linked table at the start of flash: the stack top, Reset_Handler, the two FDCAN1
    lines and TIM6 at their IRQ numbers (16 + IRQ), every other IRQ slot the default handler
    (Thumb addresses: bit 0 set)."""
    sym = _symbols(art.stm32_elf)
    raw = tmp_path / "vectors.bin"
    _run("arm-none-eabi-objcopy", "-O", "binary", "-j", ".isr_vector", art.stm32_elf, raw)
    words = struct.unpack(f"<{len(raw.read_bytes()) // 4}I", raw.read_bytes())
    assert len(words) == 16 + IRQ_COUNT
    assert words[0] == sym["_estack"] == 0x2000_8000
    assert words[1] == sym["Reset_Handler"] | 1
    special = {IRQ_FDCAN1_IT0: "FDCAN1_IT0_IRQHandler", IRQ_FDCAN1_IT1: "FDCAN1_IT1_IRQHandler",
               IRQ_TIM6_DAC: "TIM6_DAC_IRQHandler"}
    for irq in range(IRQ_COUNT):
        want = sym[special.get(irq, "default_handler")] | 1
        assert words[16 + irq] == want, (irq, hex(words[16 + irq]))
    vma = int(_run("arm-none-eabi-objdump", "-h", art.stm32_elf).split(".isr_vector")[1].split()[2], 16)
    assert vma == 0x0800_0000


def test_sizes_are_printed_and_the_docs_quote_them(art: cbuild.Artefacts) -> None:
    """text / data / bss of the kit, the app, the hardware layer and the whole image, as
    arm-none-eabi-size gives them; docs/FIRMWARE.md's table must carry the same figures."""
    rows = {
        "the kit (`ddmr_drive.o` + `ddmr_e2e.o`)": _sum(art, KIT_OBJS),
        "the drive app (`drive_app.o`)": _sum(art, APP_OBJS),
        "the hardware layer (`board_stm32g431.o` + `startup_stm32g431.o` + `mini_libc.o`)": _sum(art, BOARD_OBJS),
        "the linked image (`ddmr_drive_stm32g431.elf`)": _size(art.stm32_elf),
    }
    doc = (REPO / "docs" / "FIRMWARE.md").read_text(encoding="utf-8")
    for label, (text, data, bss) in rows.items():
        row = f"| {label} | {text:,} | {data:,} | {bss:,} |"
        print(row)
        assert row in doc, row


# --- the host build on the board link ----------------------------------------------


class PlantLink:
    """The harness's side of the plant link, minimal: takes the board's 'B', answers every
    'P' at once with an 'E' whose counters advance STEP_R / STEP_L per period (power good,
    error-active, the fault causes of `causes`), and records every 'P'."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.listener.bind(str(path))
        self.listener.listen(1)
        self.listener.settimeout(30.0)
        self.hello: bytes | None = None
        self.periods: list[tuple[int, int, int]] = []  # (period_index, u_r_mv, u_l_mv)
        self.conn: socket.socket | None = None
        self.causes = 0  # the fault causes every 'E' reports from now on (FaultFlag hardware bits)
        self._thread = threading.Thread(target=self._serve, name="plant-link", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        try:
            conn, _ = self.listener.accept()
        except OSError:
            return
        self.conn = conn
        k = 0
        try:
            self.hello = conn.recv(64)
            while True:
                pkt = conn.recv(64)
                if not pkt:
                    return
                _, index, u_r, u_l = P_PACKET.unpack(pkt)
                self.periods.append((index, u_r, u_l))
                k += 1
                conn.send(E_PACKET.pack(b"E", (STEP_R * k) & 0xFFFF_FFFF, (STEP_L * k) & 0xFFFF_FFFF, self.causes,
                                        0, 0, 0, 1))
        except OSError:
            return

    def close(self) -> None:
        """The harness ends the link (again: nothing)."""
        conn, self.conn = self.conn, None
        if conn is not None:
            conn.shutdown(socket.SHUT_RDWR)
            conn.close()
        with contextlib.suppress(OSError):
            self.listener.shutdown(socket.SHUT_RDWR)  # wakes an accept() still waiting
        self.listener.close()
        self._thread.join(timeout=5.0)


class Controller:
    """The controller's protocol side, from the project's E2E code: its session, the drive's
    as learnt, every sent frame sealed with the pair's freshness value."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.e2e = E2EReceiver.for_controller(node_id=NODE, session=CTRL_SESSION)
        self.session_counter = 0
        self.feedback: list[EncoderFeedback] = []
        self.statuses: list[DriveStatus] = []

    def _send(self, cmd: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=frame_id(NODE, cmd), data=data, is_extended_id=False))

    def session(self, *, reply: bool = False) -> None:
        msg, fv = self.e2e.session_message(self.session_counter, reply=reply)
        self.session_counter = (self.session_counter + 1) & 0xFF
        self._send(CmdId.CONTROLLER_SESSION, encode(msg, node_id=NODE, fv=fv)[1])

    def heartbeat(self) -> None:
        """The 10 Hz pair: ControllerSession, then ControllerHeartbeat once a pair exists."""
        self.session()
        n = self.e2e.take_n(CmdId.CONTROLLER_HEARTBEAT)
        if n is not None:
            msg = ControllerHeartbeat(n & 0xFF, PROTOCOL_VERSION, CTRL_SESSION & 0xFF, 1, 0, 0)
            self._send(CmdId.CONTROLLER_HEARTBEAT, encode_controller_heartbeat(msg, node_id=NODE, fv=self.e2e.fv(n)))

    def control(self, request: int) -> None:
        n = self.e2e.take_n(CmdId.DRIVE_CONTROL)
        assert n is not None
        msg = DriveControl(n & 0xFFF, request, self.e2e.next_n(CmdId.WHEEL_VOLTAGE_CMD))
        self._send(CmdId.DRIVE_CONTROL, encode_drive_control(msg, node_id=NODE, fv=self.e2e.fv(n)))

    def command(self, u_r_mv: int, u_l_mv: int) -> None:
        n = self.e2e.take_n(CmdId.WHEEL_VOLTAGE_CMD)
        assert n is not None
        msg = WheelVoltageCmd(n & 0xFFF, True, 0, u_r_mv, u_l_mv)
        self._send(CmdId.WHEEL_VOLTAGE_CMD, encode_wheel_voltage_cmd(msg, node_id=NODE, fv=self.e2e.fv(n)))

    def wait_for(self, pred: Callable[[Any], bool], timeout_s: float, *,
                 every: Callable[[], None] | None = None, every_s: float = 0.1) -> Any:
        """The next accepted message m with pred(m), answering session frames that ask for it;
        `every()` runs every `every_s`."""
        t_end = time.monotonic() + timeout_s
        next_s = 0.0
        while time.monotonic() < t_end:
            if every is not None and time.monotonic() >= next_s:
                every()
                next_s = time.monotonic() + every_s
            msg = self.bus.recv(timeout=0.005)
            if msg is None:
                continue
            res = self.e2e.classify(msg.arbitration_id, bytes(msg.data[: msg.dlc]))
            if res.reply:
                self.session(reply=True)
            m = res.message
            if isinstance(m, EncoderFeedback):
                self.feedback.append(m)
            elif isinstance(m, DriveStatus):
                self.statuses.append(m)
            if m is not None and pred(m):
                return m
        raise AssertionError(f"nothing matched within {timeout_s} s; statuses {self.statuses[-3:]}, "
                             f"rx {self.e2e.counters.as_dict()}")


def _env(hub: HubThread, plant: PlantLink, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DDMR_")}
    env.update(DDMR_CAN_HUB=str(hub.path), DDMR_PLANT_LINK=str(plant.path), DDMR_NODE_ID=str(NODE),
               DDMR_SESSION=str(DRIVE_SESSION), DDMR_PERIOD_US=str(PERIOD_US))
    env.update(extra)
    return env


@pytest.fixture
def link(tmp_path: Path) -> Iterator[tuple[HubThread, PlantLink]]:
    hub = HubThread(tmp_path / "bus.sock")
    plant = PlantLink(tmp_path / "plant.sock")
    try:
        yield hub, plant
    finally:
        plant.close()
        hub.close()


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait(timeout=10)


class Commanding:
    """`every` for Controller.wait_for while RUNNING: a WheelVoltageCmd per call (10 ms), the
    session and heartbeat pair every 100 ms."""

    def __init__(self, ctrl: Controller, u_r_mv: int, u_l_mv: int) -> None:
        self.ctrl, self.u_r_mv, self.u_l_mv = ctrl, u_r_mv, u_l_mv
        self.last_hb_s = 0.0

    def __call__(self) -> None:
        self.ctrl.command(self.u_r_mv, self.u_l_mv)
        if time.monotonic() - self.last_hb_s >= 0.1:
            self.ctrl.heartbeat()
            self.last_hb_s = time.monotonic()


def _start(art: cbuild.Artefacts, hub: HubThread, plant: PlantLink) -> subprocess.Popen[str]:
    return subprocess.Popen([str(art.board_host)], env=_env(hub, plant), stderr=subprocess.PIPE, text=True)


def _to_running(ctrl: Controller, plant: PlantLink, cmd: Commanding) -> None:
    """From the boot hello to RUNNING with `cmd`'s voltage on the bridges (in a 'P')."""
    hello = ctrl.wait_for(lambda m: isinstance(m, DriveSession), 10.0)
    assert hello.session == DRIVE_SESSION and hello.protocol_version == PROTOCOL_VERSION
    ready = ctrl.wait_for(lambda m: isinstance(m, DriveStatus) and m.state == DriveState.READY, 10.0,
                          every=ctrl.heartbeat)
    assert ready.protocol_version == PROTOCOL_VERSION and ready.session_low == DRIVE_SESSION & 0xFF
    assert ready.fault_flags == 0
    ctrl.wait_for(lambda m: isinstance(m, EncoderFeedback) and m.enc_r != 0, 10.0, every=ctrl.heartbeat)
    before_enable = len(plant.periods)
    assert before_enable > 0 and all((u_r, u_l) == (0, 0) for _, u_r, u_l in plant.periods[:before_enable])
    ctrl.control(DriveRequest.ENABLE)
    ctrl.wait_for(lambda m: isinstance(m, DriveStatus) and m.state == DriveState.RUNNING, 10.0,
                  every=cmd, every_s=0.01)
    _wait_bridges(ctrl, plant, cmd, (cmd.u_r_mv, cmd.u_l_mv))


def _wait_bridges(ctrl: Controller, plant: PlantLink, every: Callable[[], None], u_mv: tuple[int, int]) -> int:
    """The index of the first 'P' from now on that holds u_mv."""
    first = len(plant.periods)
    t_end = time.monotonic() + 10.0
    while time.monotonic() < t_end:
        for index, u_r, u_l in plant.periods[first:]:
            if (u_r, u_l) == u_mv:
                return index
        ctrl.wait_for(lambda m: isinstance(m, EncoderFeedback), 1.0, every=every, every_s=0.01)
    raise AssertionError(f"no period held {u_mv}; the last: {plant.periods[-3:]}")


def test_host_build_handshake_feedback_and_the_bridge_voltage(art: cbuild.Artefacts,
                                                             link: tuple[HubThread, PlantLink]) -> None:
    """The same drive app as the image, on the board link: 'B' with link version 1 and the
    period; the boot hello DriveSession with DDMR_SESSION; after the session handshake
    DriveStatus READY (the power stage reported good by the plant) and EncoderFeedback
    carrying the plant's counters (right and left, since boot); 'P' every period, numbered
    from 0, 0 V until ENABLE, then the commanded voltage; exit 0 when the plant link closes."""
    hub, plant = link
    bus = UnixHubBus(channel=hub.path)
    proc = _start(art, hub, plant)
    try:
        ctrl = Controller(bus)
        _to_running(ctrl, plant, Commanding(ctrl, 1500, -1200))
        assert plant.hello == B_PACKET.pack(b"B", 1, PERIOD_US)
        inv7 = pow(STEP_R, -1, 1 << 16)
        assert len(ctrl.feedback) >= 2
        for fb in ctrl.feedback:  # one plant step count k explains both wheels
            k = (fb.enc_r * inv7) % (1 << 16)
            assert fb.enc_l == (STEP_L * k) % (1 << 16), fb
        indices = [i for i, *_ in plant.periods]
        assert indices == list(range(len(indices)))

        plant.close()
        assert proc.wait(timeout=10) == 0
        assert "link closed" in (proc.stderr.read() if proc.stderr else "")
    finally:
        _stop(proc)
        bus.shutdown()


def test_host_build_latches_a_board_fault_cause(art: cbuild.Artefacts, link: tuple[HubThread, PlantLink]) -> None:
    """The board's fault inputs reach the kit every period (ddmr_drive_board_faults): an
    overcurrent cause on the link mid-run is FAULT with OVERCURRENT and 0 V on the bridges
    while commands keep coming; while the cause holds CLEAR_FAULT and OPERATOR_CLEAR are
    refused (CAUSE_PRESENT); once it is gone a bare CLEAR_FAULT is refused
    (OPERATOR_CLEAR_REQUIRED) and OPERATOR_CLEAR accepted (READY)."""
    hub, plant = link
    bus = UnixHubBus(channel=hub.path)
    proc = _start(art, hub, plant)
    try:
        ctrl = Controller(bus)
        cmd = Commanding(ctrl, 2000, 2000)
        _to_running(ctrl, plant, cmd)
        plant.causes = int(FaultFlag.OVERCURRENT)
        fault = ctrl.wait_for(lambda m: isinstance(m, DriveStatus) and m.state == DriveState.FAULT, 10.0,
                              every=cmd, every_s=0.01)
        assert fault.fault_flags == FaultFlag.OVERCURRENT
        _wait_bridges(ctrl, plant, cmd, (0, 0))

        def refused(why: ClearRefusal) -> Callable[[Any], bool]:
            return lambda m: isinstance(m, DriveStatus) and m.clear_refusal == why

        for req in (DriveRequest.CLEAR_FAULT, DriveRequest.OPERATOR_CLEAR):
            ctrl.control(req)
            ctrl.wait_for(refused(ClearRefusal.CAUSE_PRESENT), 10.0, every=ctrl.heartbeat)
            for _ in range(2):  # the statuses after it: still refused, still FAULT
                st = ctrl.wait_for(lambda m: isinstance(m, DriveStatus), 10.0, every=ctrl.heartbeat)
                assert (st.state, st.clear_refusal) == (DriveState.FAULT, ClearRefusal.CAUSE_PRESENT), st
        plant.causes = 0
        n0 = len(plant.periods)
        t_end = time.monotonic() + 10.0
        while len(plant.periods) < n0 + 3 and time.monotonic() < t_end:  # the cause gone for a period
            time.sleep(0.01)
        ctrl.control(DriveRequest.CLEAR_FAULT)
        st = ctrl.wait_for(refused(ClearRefusal.OPERATOR_CLEAR_REQUIRED), 10.0, every=ctrl.heartbeat)
        assert st.state == DriveState.FAULT
        ctrl.control(DriveRequest.OPERATOR_CLEAR)
        st = ctrl.wait_for(lambda m: isinstance(m, DriveStatus) and m.state == DriveState.READY, 10.0,
                           every=ctrl.heartbeat)
        assert st.fault_flags == 0 and st.clear_refusal == ClearRefusal.NONE
        plant.close()
        assert proc.wait(timeout=10) == 0
    finally:
        _stop(proc)
        bus.shutdown()


def test_host_build_exits_0_when_the_hub_closes(art: cbuild.Artefacts, link: tuple[HubThread, PlantLink]) -> None:
    hub, plant = link
    proc = _start(art, hub, plant)
    try:
        t_end = time.monotonic() + 10.0
        while len(plant.periods) < 20 and time.monotonic() < t_end:
            time.sleep(0.01)
        assert len(plant.periods) >= 20
        hub.close()
        assert proc.wait(timeout=10) == 0
    finally:
        _stop(proc)


@pytest.mark.parametrize(("name", "value", "allowed"), [
    ("DDMR_NODE_ID", "64", "[0, 63]"), ("DDMR_SESSION", "0", "[1, 4294967295]"),
    ("DDMR_PERIOD_US", "abc", "[100, 100000]"),
])
def test_host_build_refuses_a_bad_variable(art: cbuild.Artefacts, link: tuple[HubThread, PlantLink],
                                           name: str, value: str, allowed: str) -> None:
    hub, plant = link
    res = subprocess.run([str(art.board_host)], env=_env(hub, plant, **{name: value}), capture_output=True,
                         text=True, timeout=10)
    assert res.returncode == 2
    assert f"{name} = {value}: an integer in {allowed}" in res.stderr
    assert plant.hello is None
