"""The ``bags`` tools (convert, play, record, run) never import each other.

Shared plumbing lives in ``bags.bagio`` (plus ``topics``, ``errors``, ``sources``); message
building lives in ``msg_conversions``. ``bags.golden`` is the one module that composes the tools
(convert -> play through the node -> record), so it is not a tool here.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

BAGS = Path(__file__).resolve().parents[1] / "bags"
TOOLS = ("convert", "play", "record", "run")
SHARED = {"bags", "bags.bagio", "bags.topics", "bags.errors", "bags.sources"}


def bags_imports(path: Path) -> set[str]:
    """Every ``bags.*`` module ``path`` imports, at top level or inside functions."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "bags":
            out.add(node.module)
            out |= {f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}".removeprefix("bags.") in TOOLS}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "bags"}
    return out


@pytest.mark.parametrize("tool", TOOLS)
def test_tool_imports_only_shared_bags_modules(tool: str) -> None:
    other = sorted(bags_imports(BAGS / f"{tool}.py") - SHARED)
    assert not other, f"bags/{tool}.py imports {other}: move what they share into bags/bagio.py"


def test_converter_builds_no_message_itself() -> None:
    """Messages are built by msg_conversions: the converter touches no rosbags message class."""
    text = (BAGS / "convert.py").read_text()
    assert ".types" not in text and "class _Builder" not in text
    assert "from msg_conversions" in text
