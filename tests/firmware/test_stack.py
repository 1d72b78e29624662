"""firmware.stack: the worst call chain from GCC's -fstack-usage / -fcallgraph-info output.
The controller's bound at -O2 holds the stack the replay image really painted, and code
with no static bound (recursion, a variable-length array, a call out of the graph) is
refused by name rather than left out of the sum."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from firmware import m4bench
from firmware.stack import StackError, worst_path
from verify.firmware_report import build_all, stack_figure

pytestmark = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None,
                                reason="gcc-arm-none-eabi not installed (.ci/run installs it)")

M4 = ["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-O2", "-fstack-usage", "-fcallgraph-info=su", "-c"]


def _ci(tmp_path: Path, name: str, src: str) -> Path:
    c = tmp_path / f"{name}.c"
    c.write_text(src)
    subprocess.run([*M4, str(c), "-o", str(tmp_path / f"{name}.o")], check=True, cwd=tmp_path, capture_output=True)
    return tmp_path / f"{name}.ci"


def test_the_controller_bound_covers_the_painted_stack() -> None:
    art = build_all(duration_s=1.0)
    total, chain = stack_figure(None, "O2")
    assert chain[0].startswith("fm_tick ") and chain[1].startswith("fm_step ")
    assert total == sum(int(c.split()[1]) for c in chain)
    rc, text = m4bench.run_replay(art.m4_replay_elf)
    fields = text.split()
    painted = int(fields[fields.index("stack") + 1])  # fm_tick and the harness's own calls, measured
    assert rc == 0 and 0 < painted <= total + 64  # the harness's frame is the 64 B of slack
    assert stack_figure(None, "O0")[0] > total  # -O0 keeps every local in a frame of its own


def test_chains_across_files_are_summed(tmp_path: Path) -> None:
    a = _ci(tmp_path, "a", "int leaf(volatile int *p);\nint mid(int x) { volatile int buf[16]; buf[3] = x;"
                           " return leaf(buf) + buf[3]; }\n")
    b = _ci(tmp_path, "b", "int leaf(volatile int *p) { volatile int t[8]; t[1] = p[0]; return t[1]; }\n")
    path = worst_path([a, b], "mid")
    assert [fn for fn, _ in path.chain] == ["mid", "leaf"]
    assert path.chain[0][1] >= 64 and path.chain[1][1] >= 32
    assert path.bytes == path.chain[0][1] + path.chain[1][1]


@pytest.mark.parametrize(
    ("src", "root", "says"),
    [
        ("extern volatile int sink;\nint b2(int n);\n"
         "int a2(int n) { sink = n; if (n > 0) { int r = b2(n - 1); sink = r; return r + 1; } return 0; }\n"
         "int b2(int n) { sink = n; if (n > 0) { int r = a2(n - 1); sink = r; return r * 3; } return 1; }\n",
         "a2", "recursion through a2"),
        ("int g(int n) { volatile char v[n]; v[0] = 1; return v[0]; }\n", "g", "g, called from the root, has a dynamic frame"),
        ("int ext(int);\nint h(int n) { return ext(n) + 1; }\n", "h", "ext, called from h"),
    ],
)
def test_no_bound_is_an_error_that_names_the_function(tmp_path: Path, src: str, root: str, says: str) -> None:
    ci = _ci(tmp_path, "x", src)
    with pytest.raises(StackError, match=says):
        worst_path([ci], root)
