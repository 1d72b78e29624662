"""firmware.stack: the worst call chain from GCC's -fstack-usage / -fcallgraph-info output.
The controller's bound at -O2 holds the stack the replay image really painted, and code
with no static bound (recursion, a variable-length array, a call out of the graph) is
refused by name rather than left out of the sum; libgcc's helpers get a graph of their own
from the linked image's disassembly."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from firmware import m4bench
from firmware.stack import StackError, helper_graph, worst_path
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


LISTING = """
00000000 <__x>:
   0:\tb510      \tpush\t{r4, lr}
   2:\tb082      \tsub\tsp, #8
   4:\tf000 f800 \tbl\t8 <__y>
   8:\td1fa      \tbne.n\t0 <__x+0x0>

00000008 <__y>:
   8:\te96d ce04 \tstrd\tip, lr, [sp, #-16]!
   c:\te92d 47f0 \tstmdb\tsp!, {r4, r5, r6, r7, r8, r9, sl, lr}
  10:\tf000 b800 \tb.w\t14 <__z>

00000014 <__z>:
  14:\t4770      \tbx\tlr

00000016 <own>:
  16:\tb500      \tpush\t{lr}
"""


def test_helper_graph_sums_each_helpers_stack_allocations(tmp_path: Path) -> None:
    """push / stmdb sp!, sub sp and a pre-indexed store to sp add up to the frame; bl and a
    branch to another function's start are calls (a branch inside the function is not);
    functions without the prefix stay out; a helper the .ci files name but no image holds
    gets a 0-byte node."""
    text = helper_graph(LISTING, named=("__gone", "__x"))
    (tmp_path / "h.ci").write_text(text)
    assert "own" not in text
    path = worst_path([tmp_path / "h.ci"], "__x")
    assert path.bytes == 64 and path.chain[:2] == (("__x", 16), ("__y", 48))
    edges = re.findall(r'sourcename: "(\w+)" targetname: "(\w+)"', text)
    assert sorted(edges) == [("__x", "__y"), ("__y", "__z")]
    assert worst_path([tmp_path / "h.ci"], "__gone").bytes == 0


def test_libgcc_division_is_bounded_from_the_linked_image(tmp_path: Path) -> None:
    """An int64 division: GCC's graph calls __aeabi_ldivmod with no frame (refused by name);
    with the helper graph of the linked image the chain goes on through libgcc's
    __udivmoddi4, each with a frame."""
    ci = _ci(tmp_path, "d", "long long f(long long a, long long b) { return a / b; }\n")
    with pytest.raises(StackError, match="__aeabi_ldivmod, called from f"):
        worst_path([ci], "f")
    elf = tmp_path / "d.elf"
    subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", "-nostdlib", "-Wl,-ef", str(tmp_path / "d.o"),
                    "-lgcc", "-o", str(elf)], check=True, capture_output=True)
    dis = subprocess.run(["arm-none-eabi-objdump", "-d", str(elf)], check=True, capture_output=True, text=True).stdout
    (tmp_path / "h.ci").write_text(helper_graph(dis))
    path = worst_path([ci, tmp_path / "h.ci"], "f")
    assert [fn for fn, _ in path.chain][:3] == ["f", "__aeabi_ldivmod", "__udivmoddi4"]
    assert all(b > 0 for fn, b in path.chain[1:3])
