"""planner_core is pure: no middleware, recording or file I/O (ruff bans imports; this also
catches the builtin open(), which ruff's banned-api cannot)."""

from __future__ import annotations

import ast
from pathlib import Path

import planner_core

BANNED_MODULES = {"zenoh", "rerun", "mcap", "service", "pathlib", "shutil", "io", "socket"}
BANNED_CALLS = {"open", "print", "input"}
BANNED_ATTRS = {"imread", "imwrite", "imdecode", "imencode", "VideoCapture"}


def test_planner_core_does_no_io() -> None:
    root = Path(planner_core.__file__).parent
    problems = []
    for path in sorted(root.glob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                names = []
            problems += [
                f"{path.name}: import {n}" for n in names if n.split(".")[0] in BANNED_MODULES
            ]
            call = node.func if isinstance(node, ast.Call) else None
            if isinstance(call, ast.Name) and call.id in BANNED_CALLS:
                problems.append(f"{path.name}:{node.lineno}: {call.id}()")
            if isinstance(node, ast.Attribute) and node.attr in BANNED_ATTRS:
                problems.append(f"{path.name}:{node.lineno}: .{node.attr}")
    assert problems == []
