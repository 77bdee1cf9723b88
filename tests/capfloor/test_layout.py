"""The house rules that keep the code readable: modules under 600 lines, functions under 80 (tables of
data excepted, listed here by name), so a split that a change needs happens with the change."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("capfloor", "minerva_models")
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80
DATA_TABLES = {"capfloor/tasksets/tabletop/taskset.py::_tasks"}  # the 20 tasks' definitions


def _sources():
    for package in PACKAGES:
        yield from sorted((ROOT / package).rglob("*.py"))


def test_no_module_passes_600_lines():
    long = {
        str(p.relative_to(ROOT)): n
        for p in _sources()
        if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert not long, f"split these modules: {long}"


def test_no_function_passes_80_lines_outside_the_data_tables():
    long = {}
    for path in _sources():
        rel = path.relative_to(ROOT).as_posix()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES and f"{rel}::{node.name}" not in DATA_TABLES:
                    long[f"{rel}::{node.name}"] = lines
    assert not long, f"split these functions into named steps: {long}"
