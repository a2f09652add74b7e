"""Imports run one way: the env at the bottom; errors, the experiment's schema and file
format, cluster helpers, the run record and checkpoint facts above it; training and
evaluation as siblings above those; the training commands and the reports above them;
the command line (analysis/cli.py, the front door) on top. Every import counts, also the
ones inside functions."""

import ast
import pathlib

REPO = pathlib.Path(__file__).parent.parent
PACKAGES = ("envs", "tuning", "analysis")
# layer, group: a module may import modules of lower layers and of its own group.
LAYERS = {
    "envs": (0, "env"),
    "tuning.errors": (1, "config"),
    "tuning.checks": (1, "config"),
    "tuning.entropy": (1, "config"),
    "tuning.collapse": (1, "config"),
    "tuning.experiment": (1, "config"),
    "tuning.experiment_file": (1, "config"),
    "tuning.pbt_block": (1, "config"),
    "tuning.cluster": (1, "config"),
    "tuning.run_record": (1, "config"),
    "tuning.checkpoints": (1, "config"),
    "tuning.storage": (1, "config"),
    "tuning.runner": (2, "training"),
    "tuning.resume": (2, "training"),
    "tuning.carry": (2, "training"),
    "tuning.learner": (2, "training"),
    "tuning.ppo_update": (2, "training"),
    "tuning.update_steps": (2, "training"),
    "tuning.jax_update": (2, "training"),
    "tuning.critic_process": (2, "training"),
    "tuning.sampler": (2, "training"),
    "tuning.model": (2, "training"),
    "tuning.callbacks": (2, "training"),
    "tuning.stoppers": (2, "training"),
    "tuning.progress": (2, "training"),
    "tuning.loggers": (2, "training"),
    "tuning.interrupt": (2, "training"),
    "tuning.retries": (2, "training"),
    "tuning.pbt": (2, "training"),
    "tuning.synchronous_pbt": (2, "training"),
    "tuning.pbt_replay": (2, "training"),
    "analysis.protocol": (1, "config"),
    "tuning.ray_version": (1, "config"),
    "analysis.episode": (2, "evaluation"),
    "analysis.gait": (2, "evaluation"),
    "analysis.evaluation": (2, "evaluation"),
    "analysis.critic": (2, "evaluation"),
    "analysis.feasibility": (2, "evaluation"),
    "analysis.video": (2, "evaluation"),
    "analysis.tables": (3, "reports"),
    "analysis.figures": (3, "reports"),
    "analysis.episode_figures": (3, "reports"),
    "analysis.learning_curve": (3, "reports"),
    "analysis.pbt_report": (3, "reports"),
    "analysis.results": (3, "reports"),
    "analysis.seeds": (3, "reports"),
    "analysis.statistics": (3, "reports"),
    "analysis.conclusions": (3, "reports"),
    "analysis.collapses": (3, "reports"),
    "analysis.publish": (3, "reports"),
    "analysis.dashboard": (3, "reports"),
    "tuning.commands": (3, "training"),
    "tuning.side_by_side": (3, "training"),
    "analysis.commands": (4, "cli"),
    "analysis.cli": (4, "cli"),
}


def _modules() -> dict[str, pathlib.Path]:
    return {
        ".".join(path.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__"): path
        for package in PACKAGES
        for path in (REPO / package).glob("*.py")
    }


def _layer(module: str) -> tuple[int, str]:
    return LAYERS.get(module) or LAYERS[module.split(".")[0]]  # envs.* are all the env


def _imports(path: pathlib.Path) -> set[str]:
    """The project modules a file imports, anywhere in it but under `if TYPE_CHECKING:`.
    `from package import module` depends on the module; `from package import name` on
    the package."""
    modules = _modules()
    found = set()
    pending = list(ast.parse(path.read_text()).body)
    while pending:
        node = pending.pop()
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            continue
        pending.extend(ast.iter_child_nodes(node))
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name in modules}
        elif isinstance(node, ast.ImportFrom) and node.module in modules:
            for alias in node.names:
                found.add(
                    f"{node.module}.{alias.name}" if f"{node.module}.{alias.name}" in modules else node.module
                )
    return found - {"tuning", "analysis"}  # empty __init__ files


def test_every_module_has_a_layer():
    assert set(m for m in _modules() if not m.startswith("envs") and m not in PACKAGES) <= set(LAYERS)
    for package in ("tuning", "analysis"):  # nothing hides in them
        assert not [
            n
            for n in ast.parse((REPO / package / "__init__.py").read_text()).body
            if not isinstance(n, ast.Expr)
        ]


def test_no_module_imports_a_higher_layer_or_a_sibling_group():
    wrong = []
    for module, path in _modules().items():
        if module in ("tuning", "analysis"):
            continue
        layer, group = _layer(module)
        for imported in _imports(path):
            other_layer, other_group = _layer(imported)
            if other_layer > layer or (other_layer == layer and other_group != group):
                wrong.append(f"{module} ({group}) imports {imported} ({other_group})")
    assert not wrong, wrong


def test_no_circle_of_imports():
    graph = {module: _imports(path) - {module} for module, path in _modules().items()}
    state: dict[str, str] = {}

    def visit(module: str, trail: list[str]) -> None:
        state[module] = "open"
        for imported in graph.get(module, ()):
            if state.get(imported) == "open":
                raise AssertionError(" -> ".join([*trail, module, imported]))
            if imported not in state:
                visit(imported, [*trail, module])
        state[module] = "done"

    for module in graph:
        if module not in state:
            visit(module, [])
