"""Static rules for the runtime modules: integer-only, no true division, no containers in steps.

Walks the AST of each runtime module (the code that would be C on the MCU) and fails on
float literals, `/`, float(), math/numpy/cmath/decimal/fractions/statistics imports, and on
container displays, comprehensions or container constructors inside step functions.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[2] / "firmware_model"
RUNTIME_MODULES = (
    "qmath",
    "qsqrt",
    "qtrig",
    "qfal",
    "qformats",
    "signals",
    "sin_table_q30",
    "root4_table",
    "controller",
    "instrument",
    "config_check",
    "params",
)
BANNED_MODULES = {"math", "cmath", "numpy", "decimal", "fractions", "statistics", "random", "sim", "hil"}
ALLOWED_IMPORTS = {"__future__", "enum", "typing", "firmware_model"}
# Functions called every tick: they must not build containers (C: no malloc, no VLAs).
STEP_FUNCTIONS = {
    "step",
    "_outer",
    "update_com_pose",
    "outer_due",
    "set_reference",
    "eso_update",
    "smc_update",
    "q29_fal_q24",
    "q29_root4_q24",
    "isqrt_u64",
    "q30_sin",
    "q30_cos",
    "_q30_sin_quarter",
    "q32_sat",
    "q32_clamp",
    "q_rshift_rnd",
    "q_mul_rnd",
    "q32_sat_add",
    "q32_sat_sub",
    "q32_sat_neg",
    "q32_sat_abs",
    "q_sgn",
    "q_scale_apply",
    "s32_from_u32",
}
CONTAINER_CALLS = {"list", "dict", "tuple", "set", "frozenset", "bytearray", "bytes", "float", "complex"}


def runtime_violations(source: str) -> list[str]:
    """Every rule violation in one module's source, as 'line: what' strings."""
    tree = ast.parse(source)
    out: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, (float, complex)):
            out.append(f"{node.lineno}: float literal {node.value!r}")
        elif isinstance(node, (ast.BinOp, ast.AugAssign)) and isinstance(node.op, ast.Div):
            out.append(f"{node.lineno}: true division")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in {"float", "complex"}:
            out.append(f"{node.lineno}: {node.func.id}() call")
        elif isinstance(node, ast.Import):
            for a in node.names:
                root = a.name.split(".")[0]
                if root in BANNED_MODULES or root not in ALLOWED_IMPORTS:
                    out.append(f"{node.lineno}: import {a.name}")
        elif isinstance(node, ast.ImportFrom):
            root = (node.module or "").split(".")[0]
            if root in BANNED_MODULES or root not in ALLOWED_IMPORTS:
                out.append(f"{node.lineno}: from {node.module} import")
            elif node.module in {"firmware_model.config", "firmware_model.boundary"}:
                # config types only (annotations); the quantizer itself is build time
                names = {a.name for a in node.names}
                if node.module == "firmware_model.boundary" or names - {"FixedConfig", "Scale"}:
                    out.append(f"{node.lineno}: runtime imports build-time {node.module}")
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)) and fn.name in STEP_FUNCTIONS:
            for node in ast.walk(fn):
                if isinstance(node, (ast.List, ast.Dict, ast.Set)) or (
                    isinstance(node, ast.Tuple) and isinstance(node.ctx, ast.Load)
                ):
                    out.append(f"{node.lineno}: container display in {fn.name}")
                elif isinstance(node, (ast.ListComp, ast.DictComp, ast.SetComp, ast.GeneratorExp, ast.Lambda)):
                    out.append(f"{node.lineno}: comprehension/lambda in {fn.name}")
                elif isinstance(node, ast.JoinedStr):
                    out.append(f"{node.lineno}: f-string in {fn.name}")
                elif (
                    isinstance(node, ast.Call)
                    and isinstance(node.func, ast.Name)
                    and node.func.id in CONTAINER_CALLS
                ):
                    out.append(f"{node.lineno}: {node.func.id}() in {fn.name}")
    return out


@pytest.mark.parametrize("module", RUNTIME_MODULES)
def test_runtime_module_is_integer_only_and_allocation_free(module: str) -> None:
    src = (PKG / f"{module}.py").read_text()
    assert runtime_violations(src) == []


def test_every_step_function_exists() -> None:
    """The allow-list above names real functions (a rename must not silently skip a check)."""
    defined: set[str] = set()
    for module in RUNTIME_MODULES:
        tree = ast.parse((PKG / f"{module}.py").read_text())
        defined |= {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert STEP_FUNCTIONS <= defined, STEP_FUNCTIONS - defined


@pytest.mark.parametrize(
    ("snippet", "what"),
    [
        ("x = 0.5\n", "float literal"),
        ("def f(a):\n    return a / 2\n", "true division"),
        ("def f(a):\n    a /= 2\n    return a\n", "true division"),
        ("import math\n", "import math"),
        ("import numpy as np\n", "import numpy"),
        ("from math import sqrt\n", "from math import"),
        ("def f(a):\n    return float(a)\n", "float() call"),
        ("def step(a):\n    return [a]\n", "container display"),
        ("def step(a):\n    return a, a\n", "container display"),
        ("def step(a):\n    return {a: 1}\n", "container display"),
        ("def step(a):\n    return sum(i for i in a)\n", "comprehension"),
        ("def step(a):\n    return list(a)\n", "list() in step"),
        ("from firmware_model.config import quantize_config\n", "build-time"),
    ],
)
def test_checker_catches_each_violation(snippet: str, what: str) -> None:
    found = runtime_violations(snippet)
    assert any(what in v for v in found), found


def test_checker_allows_integer_code() -> None:
    ok = "def step(a, b):\n    for x, y in b:\n        a += (x * y + (1 << 3)) >> 4 // 1\n    return a\n"
    assert runtime_violations(ok) == []
