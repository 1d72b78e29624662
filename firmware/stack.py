"""Worst-case stack of a call tree from GCC's own per-function figures.

`make -C firmware m4stack` compiles the controller for the Cortex-M4 with -fstack-usage and
-fcallgraph-info=su: one VCG graph per object (`.ci`), every function a node labelled with
its frame ("40 bytes (static)") and every call an edge. `worst_path` joins the graphs and
walks down from a root: the deepest sum of frames along any call chain is the most the
call can take below its caller's frame (the frame of the root included). A frame GCC calls
"dynamic" (alloca, VLAs) or a recursive chain has no bound, and a callee outside the
graphs (libgcc's helpers) has no known frame: both raise StackError naming the function,
since a figure that silently left them out would understate the stack. `helper_graph` gives
those helpers a graph of their own, from the linked image's disassembly.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from common.errors import DdmrError

_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
_FRAME = re.compile(r"(\d+) bytes \((static|dynamic|dynamic,bounded)\)")


class StackError(DdmrError):
    """The call graph has no bound from this root (dynamic frame, recursion, unknown callee)."""


@dataclass(frozen=True, kw_only=True)
class StackPath:
    """The deepest call chain below `root`: total bytes and (function, frame bytes) per level."""

    root: str
    bytes: int
    chain: tuple[tuple[str, int], ...]
    functions_seen: int


def _short(title: str) -> str:
    return title.rsplit(":", 1)[-1]  # "src/fm_controller.c:fm_eso_update" -> fm_eso_update


DYNAMIC = -1  # a frame GCC sizes at run time (alloca, a VLA)


def load_graph(ci_files: list[Path]) -> tuple[dict[str, int | None], dict[str, list[str]]]:
    """Frames (None: no figure, a declaration only; DYNAMIC: sized at run time) and callees
    by function name, over every .ci file (static functions keep their own file's calls)."""
    frames: dict[str, int | None] = {}
    calls: dict[str, list[str]] = {}
    for path in ci_files:
        text = path.read_text()
        for title, label in _NODE.findall(text):
            name = _short(title)
            m = _FRAME.search(label.replace("\\n", "\n"))
            frame = None if m is None else DYNAMIC if m[2] == "dynamic" else int(m[1])
            if frames.get(name) is None:
                frames[name] = frame
        for src, dst in _EDGE.findall(text):
            calls.setdefault(_short(src), []).append(_short(dst))
    return frames, calls


def worst_path(ci_files: list[Path], root: str) -> StackPath:
    frames, calls = load_graph(ci_files)
    memo: dict[str, tuple[int, tuple[tuple[str, int], ...]]] = {}

    def walk(fn: str, stack: tuple[str, ...]) -> tuple[int, tuple[tuple[str, int], ...]]:
        if fn in stack:
            raise StackError(f"recursion through {fn} ({' -> '.join((*stack, fn))}): no static bound")
        if fn in memo:
            return memo[fn]
        frame = frames.get(fn)
        if frame is None or frame == DYNAMIC:
            where = "a dynamic frame (alloca or a VLA)" if frame == DYNAMIC else "no frame figure (outside the graph)"
            raise StackError(f"{fn}, called from {stack[-1] if stack else 'the root'}, has {where}")
        best: tuple[int, tuple[tuple[str, int], ...]] = (0, ())
        for callee in sorted(set(calls.get(fn, ()))):
            sub = walk(callee, (*stack, fn))
            if sub[0] > best[0]:
                best = sub
        out = (frame + best[0], ((fn, frame), *best[1]))
        memo[fn] = out
        return out

    if root not in frames:
        raise StackError(f"{root} is not in the call graphs ({', '.join(str(p) for p in ci_files)})")
    total, chain = walk(root, ())
    return StackPath(root=root, bytes=total, chain=chain, functions_seen=len(memo))


_FUNC = re.compile(r"^[0-9a-f]+ <([^>]+)>:$")
_TARGET = re.compile(r"<([^>+]+)>$")
_PUSH_SP = re.compile(r"\[sp, #-(\d+)\]!")


def _reg_count(operands: str) -> int:
    regs = operands[operands.index("{") + 1:operands.index("}")]
    n = 0
    for r in (x.strip() for x in regs.split(",")):
        if "-" in r:  # a range, r4-r7
            lo, hi = (int(x.lstrip("r")) for x in r.split("-"))
            n += hi - lo + 1
        elif r:
            n += 1
    return n


def helper_graph(disassembly: str, prefix: str = "__", *, named: tuple[str, ...] = ()) -> str:
    """The .ci (VCG) form of the functions of an `objdump -d` listing whose names start with
    prefix: libgcc's helpers (`__aeabi_ldivmod`, `__udivmoddi4`, ...), which no .ci file
    describes. Each function's frame is every stack allocation in its body added up (push /
    stmdb sp!, sub sp, a pre-indexed store to sp; pops not subtracted: an upper bound), its
    callees the functions it calls (bl) or branches to (a tail call: counted as a call).
    A name of `named` (the helpers the .ci files name) that the listing does not hold is in no
    image: GCC's graph names a call that its code generation dropped (an int64 division
    by a constant it proved positive becomes __aeabi_ldivmod, the .ci still names
    __aeabi_uldivmod), and the linker resolves every call that remains, so it gets a
    0-byte node."""
    frames: dict[str, int] = {}
    calls: dict[str, set[str]] = {}
    fn: str | None = None
    for line in disassembly.splitlines():
        m = _FUNC.match(line)
        if m is not None:
            fn = m[1] if m[1].startswith(prefix) else None
            if fn is not None:
                frames.setdefault(fn, 0)
                calls.setdefault(fn, set())
            continue
        parts = line.split("\t")
        if fn is None or len(parts) < 3:
            continue
        op, args = parts[2].strip(), (parts[3].strip() if len(parts) > 3 else "")
        if op in ("push", "push.w") or (op in ("stmdb", "stmdb.w", "stmfd") and args.startswith("sp!")):
            frames[fn] += 4 * _reg_count(args)
        elif op in ("sub", "sub.w", "subw", "subs") and re.match(r"sp, (sp, )?#\d+$", args):
            frames[fn] += int(args.rsplit("#", 1)[1])
        elif op.startswith("str") and _PUSH_SP.search(args):
            frames[fn] += int(_PUSH_SP.search(args)[1])  # type: ignore[index]
        elif op.startswith("b"):  # bl, b, b.w, a conditional branch: to another function's start
            t = _TARGET.search(args)
            if t is not None and t[1] != fn:
                calls[fn].add(t[1])
    for name in named:
        if name.startswith(prefix) and name not in frames:
            frames[name] = 0
            calls[name] = set()
    out = ['graph: { title: "helpers"']
    out += [f'node: {{ title: "{f}" label: "{f}\\n{b} bytes (static)" }}' for f, b in sorted(frames.items())]
    out += [f'edge: {{ sourcename: "{f}" targetname: "{t}" }}' for f, ts in sorted(calls.items()) for t in sorted(ts)]
    return "\n".join(out) + "\n}\n"
