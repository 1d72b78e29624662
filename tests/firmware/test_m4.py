"""The Cortex-M4 build in QEMU mps2-an386: the replay of a recorded 20 s closed loop is
bit-exact with the model, the harness does fail on a wrong expectation, the controller
image links no float or heap symbols, and the instruction trace counts every tick."""

from __future__ import annotations

import dataclasses
import shutil
import subprocess
from pathlib import Path

import pytest

from firmware import cbuild, cgen, m4bench
from firmware.c_controller import record_closed_loop
from verify.firmware_report import EVA_KEYS, MISRA_KEYS, build_all, firmware_report

pytestmark = pytest.mark.skipif(
    shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None,
    reason="gcc-arm-none-eabi / qemu-system-arm not installed (.ci/run installs them)",
)


@pytest.fixture(scope="module")
def m4art() -> cbuild.Artefacts:
    return build_all()


def test_replay_bit_exact(m4art: cbuild.Artefacts) -> None:
    rc, text = m4bench.run_replay(m4art.m4_replay_elf)
    assert rc == 0, text
    assert "ticks 20000 mismatches 0" in text
    fields = text.split()
    assert 0 < int(fields[fields.index("stack") + 1]) < 4096 - 64  # measured inside the painted region


def test_replay_fails_on_a_wrong_expectation(tmp_path: Path) -> None:
    """A trace whose expected output at tick 57 is off by one LSB: the image must say so."""
    tr = record_closed_loop("paper-a", 0.1)
    good = cgen.render_trace_c(tr)
    lines = good.splitlines()
    start = lines.index("const int32_t fm_trace_expect_u[][2] = {")
    u_r, u_l = lines[start + 1 + 57].strip(" {},").split(", ")
    lines[start + 1 + 57] = f"    {{{int(u_r) + 1}, {u_l}}},"
    bad = "\n".join(lines) + "\n"
    (tmp_path / "m4").mkdir()
    (tmp_path / "m4" / "trace_replay.c").write_text(bad)
    (tmp_path / "m4" / "trace_bench.c").write_text(good)
    art = cbuild.build(("m4",), build_dir=tmp_path)
    rc, text = m4bench.run_replay(art.m4_replay_elf)
    assert rc == 1
    assert "ticks 100 mismatches 1 first 57" in text
    rc, text = m4bench.run_replay(art.m4_bench_elf)
    assert rc == 0 and "ticks 100 mismatches 0" in text


def test_no_float_or_heap_symbols(m4art: cbuild.Artefacts) -> None:
    names = m4bench.symbols(m4art.m4_elf)
    assert "fm_step" in names and "FM_SIN_Q30" in names
    assert m4bench.float_symbols(names) == []
    assert m4bench.heap_symbols(names) == []


def test_symbol_check_sees_soft_float_and_malloc(tmp_path: Path) -> None:
    """The detectors are not blind: a soft-float M4 object calls __aeabi_* and malloc."""
    src = tmp_path / "f.c"
    src.write_text(
        "#include <stddef.h>\nvoid *malloc(size_t);\n"
        "float f(float a, int b) { return a * (float)b; }\ndouble g(double x) { return x + 1.0; }\n"
        "void *h(void) { return malloc(4); }\n"
    )
    obj = tmp_path / "f.o"
    subprocess.run(
        ["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", "-O2", "-c", str(src), "-o", str(obj)],
        check=True,
    )
    names = m4bench.symbols(obj)
    assert {"__aeabi_fmul", "__aeabi_i2f", "__aeabi_dadd"} <= set(m4bench.float_symbols(names))
    assert m4bench.heap_symbols(names) == ["malloc"]


def test_instruction_trace_counts_every_tick(m4art: cbuild.Artefacts) -> None:
    costs = m4bench.tick_costs(m4art.m4_bench_elf)
    assert [c.tick for c in costs] == list(range(300))
    assert all(c.instructions > 0 and c.cycles >= c.instructions for c in costs)
    # outer ticks (k mod 10 == 0) run the kinematic law on top of the inner step
    inner = [c.instructions for c in costs[2:] if c.tick % 10]
    outer = [c.instructions for c in costs[2:] if c.tick % 10 == 0]
    assert sum(outer) / len(outer) > sum(inner) / len(inner) + 300


@pytest.mark.parametrize(
    ("mnemonic", "operands", "taken", "cycles"),
    [
        ("adds", "r3, r7, r6", False, 1),
        ("umull", "r0, r1, r2, r3", False, 1),
        ("mla", "r0, r1, r2, r3", False, 2),
        ("udiv", "r0, r1, r2", False, 12),
        ("ldr.w", "r3, [r4, #452]", False, 2),
        ("ldrd", "r2, r3, [r4]", False, 3),
        ("push", "{r4, r5, r6, lr}", False, 5),
        ("pop", "{r4, r5, r6, pc}", True, 7),
        ("beq.n", "1248", True, 3),
        ("beq.n", "1248", False, 1),
        ("bl", "afc <fm_step>", True, 3),
    ],
)
def test_cycle_table(mnemonic: str, operands: str, taken: bool, cycles: int) -> None:
    assert m4bench.insn_cycles(m4bench.Insn(4, mnemonic, operands), taken) == cycles


def test_report_keys(tmp_path: Path) -> None:
    rep = firmware_report(tmp_path, duration_s=1.0, proofs=False)  # MISRA and Eva: tests of their own
    assert rep["c_bit_exact"] is True and rep["c_ticks_compared"] == 3000
    assert rep["m4_bit_exact"] is True and rep["m4_ticks_compared"] == 1000
    assert rep["m4_float_symbols"] == 0 and rep["m4_heap_symbols"] == 0
    for key in ("m4_text_bytes", "m4_bss_bytes", "m4_inner_step_instructions", "m4_outer_step_instructions",
                "m4_inner_step_cycles_est", "m4_outer_step_cycles_est", "m4_cpu_share_168mhz"):
        assert rep[key] > 0, key
    assert rep["m4_data_bytes"] >= 0
    assert dataclasses.is_dataclass(cbuild.artefacts(tmp_path))
    # the paper preset's bench image (sgn(s), the other branch) is another image, other costs
    assert rep["m4_bench_preset"] == "paper"
    assert 0 < rep["m4_inner_step_cycles_est_mean_preset"] <= rep["m4_inner_step_cycles_est_preset"]
    assert (tmp_path / "m4-paper" / "m4" / "fm_m4_bench.elf").is_file()
    assert rep["m4_inner_step_cycles_est_mean_preset"] != rep["m4_inner_step_cycles_est_mean"]
    # every -O level bit-exact on the host and in QEMU, each from an image of its own
    assert rep["opt_levels_bit_exact"] == rep["opt_levels_checked"] == ["O0", "O2", "Os", "O3"]
    for level in ("O0", "Os", "O3"):
        assert (tmp_path / f"m4-{level}" / "m4" / "fm_m4_replay.elf").is_file()
    assert rep["sanitizers_clean"] is True
    assert rep["m4_stack_bytes"] <= rep["inner_tick_stack_bytes"] + 64 < rep["inner_tick_stack_bytes_o0"] + 64
    assert rep["inner_tick_stack_chain"][0].startswith("fm_tick ")
    assert rep["drive_kit_m4_text_bytes"] > 0 and rep["drive_e2e_m4_text_bytes"] > 0
    # every key of the report is in docs/FIRMWARE.md (a key added or renamed without its doc fails)
    doc = (Path(__file__).resolve().parents[2] / "docs" / "FIRMWARE.md").read_text(encoding="utf-8")
    assert [k for k in (*rep, *EVA_KEYS, *MISRA_KEYS) if f"`{k}`" not in doc] == []


@pytest.mark.parametrize("level", ["O2", "O0"])
def test_the_block_log_prices_every_tick_as_the_instruction_log(tmp_path: Path, level: str) -> None:
    """tick_costs_blocks (translation blocks expanded from the disassembly, for whole runs)
    gives tick_costs' exact instructions, cycles and per-function split on every tick, on
    two code layouts (the blocks split at other places: page ends, branch targets)."""
    tr = record_closed_loop("paper-a", 0.06)
    (tmp_path / "m4").mkdir()
    (tmp_path / "m4" / "trace_bench.c").write_text(cgen.render_trace_c(tr))
    elf = tmp_path / "m4" / "fm_m4_bench.elf"
    cbuild.build((str(elf), f"M4OPT=-{level}"), build_dir=tmp_path)
    exact = m4bench.tick_costs(elf)
    assert len(exact) == 60 and max(c.cycles for c in exact) > 1000
    assert m4bench.tick_costs_blocks(elf) == exact


def test_firmware_cycles_prices_a_whole_run() -> None:
    from verify.firmware_cycles import scenario_cycles

    r = scenario_cycles("warehouse-blocked", "default")
    assert r.bit_exact and r.ticks == 11_000
    assert 0 < r.inner_mean_cycles <= r.inner_worst_cycles < r.outer_worst_cycles
    assert sum(r.inner_worst_by_function.values()) == r.inner_worst_cycles
    assert "fm_step" in r.inner_worst_by_function
