"""Worst-case stack of a call tree from GCC's own per-function figures.

`make -C firmware m4stack` compiles the controller for the Cortex-M4 with -fstack-usage and
-fcallgraph-info=su: one VCG graph per object (`.ci`), every function a node labelled with
its frame ("40 bytes (static)") and every call an edge. `worst_path` joins the graphs and
walks down from a root: the deepest sum of frames along any call chain is the most the
call can take below its caller's frame (the frame of the root included). A frame GCC calls
"dynamic" (alloca, VLAs) or a recursive chain has no bound, and a callee outside the
graphs (libgcc's helpers) has no known frame: both raise StackError naming the function,
since a figure that silently left them out would understate the stack.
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
