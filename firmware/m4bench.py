"""Cortex-M4 figures of the C firmware from QEMU mps2-an386 (host side, standard library).

- `run_replay(elf)`: runs a replay image under qemu-system-arm with semihosting; returns
  the exit status and what the image printed.
- `tick_costs(elf, inner_per_outer)`: runs the bench replay image once more with QEMU's
  one-instruction-per-block execution log (`-singlestep -d exec,nochain`), so every executed
  instruction is one log line with its PC. The harness brackets each tick with
  fm_bench_begin/fm_bench_end; the lines between the two, minus those of an empty bracket
  (the calibration pair the harness runs first), are that tick's instructions, counted
  exactly. Each one is priced with the Cortex-M4 instruction timings (Cortex-M4 TRM,
  "Processor instruction timings"), zero-wait-state memory, pipeline refill P = 2:
  data processing 1; MUL/UMULL/SMULL/UMLAL/SMLAL 1; MLA/MLS 2; SDIV/UDIV 12 (their worst
  case); single loads/stores 2 (no pipelining credit); LDRD/STRD 3; LDM/STM/PUSH/POP 1 + N
  registers (+ P when PC is loaded); taken branches, BL, BX 1 + P; branches not taken 1.
  A branch is taken when the next executed PC is not the next instruction.
- `elf_sizes`, `float_symbols`, `heap_symbols`: from arm-none-eabi-size / -nm.
"""

from __future__ import annotations

import bisect
import re
import subprocess
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

QEMU = "qemu-system-arm"
QEMU_ARGS = ("-M", "mps2-an386", "-nographic", "-semihosting-config", "enable=on,target=native")
PIPELINE_REFILL = 2
TB_PAGE_BYTES = 1024  # QEMU's target page on Arm M-profile: a translation block never crosses one
DIV_CYCLES = 12

_FLOAT_RE = re.compile(r"^(__aeabi_[fd]\w*|__aeabi_\w*2[fd]|__\w*[sd]f\d?|__\w*[sd]f2\w*)$")
_HEAP_RE = re.compile(r"^(_?malloc|_?free|_?calloc|_?realloc|_sbrk\w*|sbrk|_malloc_r|_free_r|__heap\w*|end)$")
_LINE_RE = re.compile(r"^\s*([0-9a-f]+):\t([0-9a-f ]+?)\s*\t(\S+)\s*(.*)$")
_TRACE_RE = re.compile(r"^Trace \d+: 0x[0-9a-f]+ \[[0-9a-f]+/([0-9a-f]+)/")


class M4Error(RuntimeError):
    """QEMU or a binutils tool failed or is missing; the message says which."""


def _run(cmd: list[str], *, timeout: float) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except FileNotFoundError as exc:
        raise M4Error(f"{cmd[0]} not found (apt-get install gcc-arm-none-eabi qemu-system-arm)") from exc
    except subprocess.TimeoutExpired as exc:
        raise M4Error(f"{' '.join(cmd)} timed out after {timeout} s") from exc


def run_replay(elf: Path, *, timeout: float = 120.0) -> tuple[int, str]:
    res = _run([QEMU, *QEMU_ARGS, "-kernel", str(elf)], timeout=timeout)
    return res.returncode, res.stdout + res.stderr


def elf_sizes(elf: Path) -> dict[str, int]:
    res = _run(["arm-none-eabi-size", "-B", str(elf)], timeout=30)
    if res.returncode != 0:
        raise M4Error(res.stderr.strip())
    text, data, bss = (int(v) for v in res.stdout.splitlines()[1].split()[:3])
    return {"text": text, "data": data, "bss": bss}


def symbols(elf: Path) -> list[str]:
    res = _run(["arm-none-eabi-nm", str(elf)], timeout=30)
    if res.returncode != 0:
        raise M4Error(res.stderr.strip())
    return [line.split()[-1] for line in res.stdout.splitlines() if line.strip()]


def float_symbols(names: list[str]) -> list[str]:
    return sorted(n for n in names if _FLOAT_RE.match(n))


def heap_symbols(names: list[str]) -> list[str]:
    return sorted(n for n in names if _HEAP_RE.match(n))


@dataclass(frozen=True)
class Insn:
    size: int
    mnemonic: str
    operands: str


def disassemble(elf: Path) -> dict[int, Insn]:
    res = _run(["arm-none-eabi-objdump", "-d", str(elf)], timeout=60)
    if res.returncode != 0:
        raise M4Error(res.stderr.strip())
    out: dict[int, Insn] = {}
    for line in res.stdout.splitlines():
        m = _LINE_RE.match(line)
        if m and not m.group(3).startswith("."):
            size = 2 * len(m.group(2).split())
            out[int(m.group(1), 16)] = Insn(size, m.group(3), m.group(4))
    return out


def _base(mnemonic: str) -> str:
    """Mnemonic without width suffix, condition and S flag handling kept simple."""
    return mnemonic.split(".")[0]


_CONDS = ("eq", "ne", "cs", "cc", "hs", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le", "al")


def insn_cycles(ins: Insn, taken: bool) -> int:
    """Cortex-M4 cycles of one executed instruction (see the module docstring)."""
    m = _base(ins.mnemonic)
    regs = ins.operands.count(",") + 1 if "{" in ins.operands else 0
    loads_pc = "pc" in ins.operands.split("}")[0] if "{" in ins.operands else False
    if m in ("push", "pop", "stmdb", "ldmia", "ldm", "stm", "stmia", "ldmdb") or m.startswith(("ldm", "stm")):
        return 1 + regs + (PIPELINE_REFILL if loads_pc else 0)
    if m in ("ldrd", "strd"):
        return 3
    if m.startswith(("ldr", "str")):
        return 2 + (PIPELINE_REFILL if m.startswith("ldr") and ins.operands.startswith("pc") else 0)
    if m in ("sdiv", "udiv"):
        return DIV_CYCLES
    if m in ("mla", "mls"):
        return 2
    if m in ("b", "bl", "bx", "blx", "cbz", "cbnz") or (m.startswith("b") and m[1:] in _CONDS):
        return 1 + PIPELINE_REFILL if taken else 1
    if taken:  # a data-processing instruction that writes pc
        return 1 + PIPELINE_REFILL
    return 1


@dataclass(frozen=True, kw_only=True)
class TickCost:
    tick: int
    instructions: int
    cycles: int
    # estimated cycles per function the tick executed in (by the symbol holding each pc;
    # an inlined callee counts as its caller), the bracket's own calibration left out
    by_function: tuple[tuple[str, int], ...] = ()


def function_ranges(elf: Path) -> list[tuple[int, int, str]]:
    """(start, end, name) of every sized function symbol (Thumb bit cleared), by address."""
    res = _run(["arm-none-eabi-nm", "-S", "--defined-only", str(elf)], timeout=30)
    if res.returncode != 0:
        raise M4Error(res.stderr.strip())
    out = []
    for line in res.stdout.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[2] in ("T", "t", "W", "w"):
            start = int(parts[0], 16) & ~1
            out.append((start, start + int(parts[1], 16), parts[3]))
    return sorted(out)


def _owner_lookup(elf: Path) -> Callable[[int], str]:
    """pc -> the name of the function symbol holding it ("?" outside every one)."""
    ranges = function_ranges(elf)
    starts = [r[0] for r in ranges]

    def owner(pc: int) -> str:
        i = bisect.bisect_right(starts, pc) - 1
        return ranges[i][2] if i >= 0 and pc < ranges[i][1] else "?"

    return owner


def _tick(t: int, ni: int, nc: int, per: dict[str, int], cal: tuple[int, int, dict[str, int]]) -> TickCost:
    """One bracketed region's cost less the empty bracket's (cal), per function too."""
    fn = dict(per)
    for k, v in cal[2].items():
        fn[k] = fn.get(k, 0) - v
    fns = tuple(sorted(((k, v) for k, v in fn.items() if v), key=lambda x: (-x[1], x[0])))
    return TickCost(tick=t, instructions=ni - cal[0], cycles=nc - cal[1], by_function=fns)


def split_ticks(costs: list[TickCost], inner_per_outer: int) -> tuple[list[TickCost], list[TickCost]]:
    """(inner, outer) ticks, ticks 0 and 1 (the start: no velocity yet, the ESO's seed) left out."""
    inner = [c for c in costs if c.tick >= 2 and c.tick % inner_per_outer]
    outer = [c for c in costs if c.tick >= 2 and c.tick % inner_per_outer == 0]
    return inner, outer


def mean_by_function(costs: list[TickCost]) -> dict[str, float]:
    """Mean cycles per tick of each function over costs, largest first."""
    tot: dict[str, int] = {}
    for c in costs:
        for fn, cyc in c.by_function:
            tot[fn] = tot.get(fn, 0) + cyc
    return {fn: round(cyc / len(costs), 1) for fn, cyc in sorted(tot.items(), key=lambda x: (-x[1], x[0]))}


def _symbol_address(elf: Path, name: str) -> int:
    res = _run(["arm-none-eabi-nm", str(elf)], timeout=30)
    for line in res.stdout.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[2] == name:
            return int(parts[0], 16)
    raise M4Error(f"{elf}: no symbol {name}")


def tick_costs(elf: Path, *, timeout: float = 300.0) -> list[TickCost]:
    """Exact instructions and estimated cycles of every tick of a bench replay image."""
    begin = _symbol_address(elf, "fm_bench_begin")
    end = _symbol_address(elf, "fm_bench_end")
    code = disassemble(elf)
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "exec.log"
        cmd = [QEMU, *QEMU_ARGS, "-singlestep", "-d", "exec,nochain", "-D", str(log), "-kernel", str(elf)]
        res = _run(cmd, timeout=timeout)
        if res.returncode != 0:
            raise M4Error(f"bench replay exited {res.returncode}: {res.stdout.strip()[-300:]}")
        pcs: list[int] = []
        with log.open() as fh:
            for line in fh:
                m = _TRACE_RE.match(line)
                if m:
                    pcs.append(int(m.group(1), 16))
    regions: list[tuple[int, int]] = []
    i = 0
    n = len(pcs)
    while i < n:
        if pcs[i] == begin:
            j = i + 1
            while j < n and pcs[j] != end:
                j += 1
            regions.append((i, j))
            i = j
        i += 1
    if len(regions) < 2:
        raise M4Error(f"{elf}: no bracketed ticks in the execution log")

    owner = _owner_lookup(elf)

    def cost(a: int, b: int) -> tuple[int, int, dict[str, int]]:
        cyc = 0
        per: dict[str, int] = {}
        for k in range(a, b):
            ins = code.get(pcs[k])
            if ins is None:
                raise M4Error(f"executed pc 0x{pcs[k]:x} not in the disassembly")
            c = insn_cycles(ins, pcs[k + 1] != pcs[k] + ins.size)
            cyc += c
            fn = owner(pcs[k])
            per[fn] = per.get(fn, 0) + c
        return b - a, cyc, per

    cal = cost(*regions[0])
    return [_tick(t, *cost(a, b), cal) for t, (a, b) in enumerate(regions[1:])]


_PC_WRITERS = ("pop", "ldm", "ldmia", "ldmdb", "ldr", "mov", "add")


def _ends_block(ins: Insn) -> bool:
    """True for an instruction after which QEMU ends a translation block: a branch or a
    write to pc, a breakpoint (semihosting) or a supervisor call."""
    m = _base(ins.mnemonic)
    if m in ("b", "bl", "bx", "blx", "cbz", "cbnz", "bkpt", "svc", "tbb", "tbh") or (
            m.startswith("b") and m[1:] in _CONDS):
        return True
    if m.startswith(_PC_WRITERS):
        ops = ins.operands
        return ("{" in ops and "pc" in ops.split("}")[0]) or ops.startswith("pc")
    return False


@dataclass(frozen=True)
class _Block:
    insns: int
    cycles_fallthrough: int  # the last instruction not taken
    cycles_taken: int
    fallthrough: int  # pc after the last instruction
    owner: str


def tick_costs_blocks(elf: Path, *, timeout: float = 1800.0) -> list[TickCost]:
    """tick_costs for a whole run (replay_costs_blocks; M4Error unless the image exits 0)."""
    rc, text, costs = replay_costs_blocks(elf, timeout=timeout)
    if rc != 0:
        raise M4Error(f"replay exited {rc}: {text.strip()[-300:]}")
    return costs


def replay_costs_blocks(elf: Path, *, timeout: float = 1800.0) -> tuple[int, str, list[TickCost]]:
    """One run of a replay image: its exit status, what it printed, and every tick's cost.
    QEMU logs translation blocks (-d exec,nochain, no -singlestep), streamed through a FIFO
    and never stored, and each block is expanded to its instructions from the disassembly
    (it runs from its start to the first branch or pc write, or to the end of QEMU's target
    page). Same figures as tick_costs, far less log: every tick of a 60 s replay."""
    import os
    import threading

    begin = _symbol_address(elf, "fm_bench_begin")
    end = _symbol_address(elf, "fm_bench_end")
    code = disassemble(elf)
    owner = _owner_lookup(elf)
    blocks: dict[int, _Block] = {}

    def block(pc0: int) -> _Block:
        pc = pc0
        cyc = 0
        n = 0
        page = pc0 // TB_PAGE_BYTES
        while True:
            ins = code.get(pc)
            if ins is None:
                raise M4Error(f"executed pc 0x{pc:x} not in the disassembly")
            n += 1
            nxt = pc + ins.size
            nxt_ins = code.get(nxt)
            # QEMU ends a block at a branch, and before an instruction that starts on or
            # reaches into the next page
            last_byte = nxt + (nxt_ins.size if nxt_ins else 2) - 1
            if _ends_block(ins) or last_byte // TB_PAGE_BYTES != page:
                b = _Block(n, cyc + insn_cycles(ins, False), cyc + insn_cycles(ins, True), nxt, owner(pc0))
                blocks[pc0] = b
                return b
            cyc += insn_cycles(ins, False)
            pc = nxt

    out: list[TickCost] = []
    with tempfile.TemporaryDirectory() as tmp:
        fifo = Path(tmp) / "exec.fifo"
        os.mkfifo(fifo)
        cmd = [QEMU, *QEMU_ARGS, "-d", "exec,nochain", "-D", str(fifo), "-kernel", str(elf)]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        tail: list[str] = []
        reader = threading.Thread(target=lambda: tail.append(proc.stdout.read() if proc.stdout else ""), daemon=True)
        reader.start()
        timer = threading.Timer(timeout, proc.kill)
        timer.start()
        try:
            inside = False
            prev: _Block | None = None
            ni = nc = 0
            per: dict[str, int] = {}
            calib: tuple[int, int, dict[str, int]] | None = None
            with fifo.open() as fh:
                for line in fh:
                    mt = _TRACE_RE.match(line)
                    if mt is None:
                        continue
                    pc = int(mt.group(1), 16)
                    if prev is not None:  # the previous block's last instruction: taken?
                        c = prev.cycles_fallthrough if pc == prev.fallthrough else prev.cycles_taken
                        ni += prev.insns
                        nc += c
                        per[prev.owner] = per.get(prev.owner, 0) + c
                        prev = None
                    if pc == end and inside:
                        inside = False
                        if calib is None:
                            calib = (ni, nc, per)
                        else:
                            out.append(_tick(len(out), ni, nc, per, calib))
                    if pc == begin:
                        inside = True
                        ni = nc = 0
                        per = {}
                    if inside:
                        prev = blocks.get(pc) or block(pc)
        finally:
            rc = proc.wait()
            timer.cancel()
            reader.join(timeout=10)
    if not out:
        raise M4Error(f"{elf}: no bracketed ticks in the execution log (exit {rc}: {''.join(tail).strip()[-300:]})")
    return rc, "".join(tail), out

