"""The test protocol's numbers (analysis/protocol.py) are written once: every command,
table, figure and report takes them from there."""

import ast
import pathlib

from analysis import protocol

REPO = pathlib.Path(__file__).parent.parent
PROTOCOL = REPO / "analysis" / "protocol.py"
PROSE = (f"{protocol.EPISODES_PER_TERRAIN} episodes", protocol.seed_range())


def _docstrings(tree: ast.AST) -> set[int]:
    return {
        id(node.body[0].value)
        for node in ast.walk(tree)
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
        and node.body
        and isinstance(node.body[0], ast.Expr)
        and isinstance(node.body[0].value, ast.Constant)
    }


def _retyped(path: pathlib.Path) -> list[str]:
    """Where a file writes the protocol's numbers itself: in text it prints (docstrings
    aside), as an `episodes` default, or as the default of --episodes."""
    tree = ast.parse(path.read_text())
    docstrings, found = _docstrings(tree), []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            found += [f"{path.name}:{node.lineno}: {text!r}" for text in PROSE if text in node.value]
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            arguments = node.args.args[-len(node.args.defaults) :] if node.args.defaults else []
            for argument, default in zip(arguments, node.args.defaults):
                if (
                    argument.arg == "episodes"
                    and getattr(default, "value", None) == protocol.EPISODES_PER_TERRAIN
                ):
                    found.append(f"{path.name}:{node.lineno}: episodes = {default.value}")
        if isinstance(node, ast.Call):
            arguments = [a.value for a in node.args if isinstance(a, ast.Constant)]
            defaults = [
                k.value for k in node.keywords if k.arg == "default" and isinstance(k.value, ast.Constant)
            ]
            if "--episodes" in arguments and any(d.value == protocol.EPISODES_PER_TERRAIN for d in defaults):
                found.append(f"{path.name}:{node.lineno}: --episodes default")
            if (
                arguments[:1] == ["episodes"]
                and len(node.args) == 2
                and isinstance(node.args[1], ast.Constant)
            ):
                found.append(f"{path.name}:{node.lineno}: get('episodes', {node.args[1].value})")
    return found


def test_the_protocols_numbers_are_written_once():
    """Before: "100 episodes" (or its default) stood in 7 places of analysis/."""
    sources = [path for package in ("analysis", "tuning") for path in sorted((REPO / package).glob("*.py"))]
    assert not [place for path in sources if path != PROTOCOL for place in _retyped(path)]
