"""Values of a scenario file rewritten in the file's own text (`ddmr tune` writes its tuned
copy so): tomllib drops comments, and a scenario file's comments are its author's notes
on the robot, so only the value of each edited key changes, its line's comment stays, a
missing key is added at the end of its table and a missing table at the end of the file.
The result is read back with tomllib and must hold exactly the values asked for; a layout
this editor does not handle (a dotted key or an inline table in place of the table) raises
TomlEditError rather than write a file that says something else.
"""

from __future__ import annotations

import json
import math
import re
import sys
from collections.abc import Mapping
from typing import Any

from common.errors import DdmrError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

_HEADER_RE = re.compile(r"^\s*\[([^\[\]]+)\]\s*(?:#.*)?$")


class TomlEditError(DdmrError):
    """The text could not be edited in place to hold the values asked for."""


def toml_value(v: Any) -> str:
    """One value as TOML writes it; a float by repr, so that it reads back bit for bit."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    raise TomlEditError(f"no TOML form for {v!r} ({type(v).__name__})")


def _table_of(line: str) -> str | None:
    m = _HEADER_RE.match(line)
    return None if m is None else ".".join(part.strip().strip('"') for part in m.group(1).split("."))


def _span(lines: list[str], table: str) -> tuple[int, int] | None:
    """[first, end) of the lines of `table` ("" = the root, before any header); None: absent."""
    start = 0 if table == "" else None
    for i, line in enumerate(lines):
        t = _table_of(line)
        if t is None:
            continue
        if start is not None:
            return start, i
        if t == table:
            start = i + 1
    return None if start is None else (start, len(lines))


def _set_one(lines: list[str], table: str, key: str, text: str) -> list[str]:
    span = _span(lines, table)
    if span is None:
        if lines and not lines[-1].endswith("\n"):
            lines[-1] += "\n"
        return [*lines, "\n", f"[{table}]\n", f"{key} = {text}\n"]
    lo, hi = span
    key_re = re.compile(rf"^(\s*{re.escape(key)}\s*=\s*)([^#\r\n]*?)(\s*#[^\r\n]*)?(\r?\n)?$")
    last = lo - 1
    for i in range(lo, hi):
        m = key_re.match(lines[i])
        if m:
            lines[i] = f"{m.group(1)}{text}{m.group(3) or ''}{m.group(4) or ''}"
            return lines
        stripped = lines[i].strip()
        if stripped and not stripped.startswith("#"):
            last = i
    at = last + 1 if last >= lo else lo
    eol = "\r\n" if lines and lines[0].endswith("\r\n") else "\n"
    return [*lines[:at], f"{key} = {text}{eol}", *lines[at:]]


def _read(doc: dict[str, Any], table: str, key: str) -> Any:
    node: Any = doc
    for part in [p for p in table.split(".") if p]:
        node = node.get(part) if isinstance(node, dict) else None
    return node.get(key) if isinstance(node, dict) else None


def set_values(text: str, values: Mapping[tuple[str, str], Any]) -> str:
    """`text` with each (table, key) set to its value (table "" is the file's root)."""
    lines = text.splitlines(keepends=True)
    for (table, key), v in values.items():
        lines = _set_one(lines, table, key, toml_value(v))
    out = "".join(lines)
    try:
        doc = tomllib.loads(out)
    except tomllib.TOMLDecodeError as exc:
        raise TomlEditError(f"the edited text is not TOML ({exc})") from None
    wrong = [f"{t + '.' if t else ''}{k}" for (t, k), v in values.items() if _read(doc, t, k) != v]
    if wrong:
        raise TomlEditError(f"editing the text in place did not set {', '.join(wrong)} (a dotted key or an inline "
                            "table where a [table] was expected)")
    return out
