"""The arrows of docs/architecture.md, read from the source: a new import that breaks one fails here.

Only the source is parsed (``ast``), nothing is imported, so this takes well under a second.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "armnet_rl"
# The research tooling, a subpackage of its own: it may import the core, the core never imports it.
TOOLING = ("lab",)
# The sigma-delta layers and their two inference engines: plain PyTorch / numpy, no RL.
LAYERS = ("sdnn", "models", "events", "netx_sim")
# The environment: the task, the camera and the scene know nothing of networks.
ENVIRONMENT = ("task", "envs", "camera", "scene", "panel_drawing", "augment")
RL_PACKAGES = ("torchrl", "tensordict", "gymnasium", "hydra", "omegaconf")
NETWORKS = ("sdnn", "models", "qnet", "events", "netx_sim", "onnx_export", "agent")
# Third-party packages a module may import inside a function: optional extras.
OPTIONAL = ("onnx", "onnxruntime", "stable_baselines3")


def _module(path: Path) -> str:
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> list[tuple[str, bool]]:
    """``(imported name, at the top of the file)`` for every import; project modules without ``armnet_rl.``."""
    tree = ast.parse(path.read_text())
    package = _module(path).split(".")[:-1] if path.name != "__init__.py" else _module(path).split(".")
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                names = [".".join(base + [node.module])] if node.module else [".".join(base + [a.name]) for a in node.names]
            else:
                names = [node.module.removeprefix("armnet_rl.") if node.module.startswith("armnet_rl.") else node.module]
        elif isinstance(node, ast.Import):
            names = [a.name.removeprefix("armnet_rl.") if a.name.startswith("armnet_rl.") else a.name for a in node.names]
        else:
            continue
        out += [(n.strip("."), node in tree.body) for n in names]
    return out


MODULES = {_module(p): _imports(p) for p in sorted(PACKAGE.rglob("*.py"))}
PROJECT = set(MODULES)


def _is(name: str, group) -> bool:
    return any(name == g or name.startswith(g + ".") for g in group)


def _project(imports):
    return [(n, top) for n, top in imports if n in PROJECT or n.split(".")[0] in PROJECT]


def test_the_parser_sees_the_real_graph():
    # A check that reads nothing would pass everything: the known arrows must be there.
    assert ("agent", True) in _project(MODULES["training"]) and ("sdnn", True) in _project(MODULES["models"])
    assert ("lab.options", True) in _project(MODULES["lab.experiments"])
    assert ("lab.options", True) in _project(MODULES["lab.bench.train_bench"])  # two dots up from lab/bench/
    assert ("training", True) in _project(MODULES["lab.bench.train_bench"])  # three dots up
    assert len(PROJECT) > 30


@pytest.mark.parametrize("module", sorted(m for m in PROJECT if not _is(m, TOOLING)))
def test_the_core_never_imports_the_research_tooling(module):
    assert not [n for n, _ in _project(MODULES[module]) if _is(n, TOOLING)]


def test_the_tooling_lives_in_its_own_room():
    # The suites, the summary, the diagnosis and the benchmarks import the whole stack; at the top
    # of the package they would read as part of the core.
    assert {"lab.experiments", "lab.summary", "lab.diagnose", "lab.bench.__main__"} <= PROJECT
    assert not {"experiments", "summary", "diagnose", "bench"} & PROJECT


@pytest.mark.parametrize("module", LAYERS)
def test_the_layers_know_nothing_of_rl(module):
    names = [n for n, _ in MODULES[module]]
    assert not [n for n in names if n.split(".")[0] in RL_PACKAGES]
    assert not [n for n in names if _is(n, ("agent", "config", "training", "qnet", "envs", "task", "evaluation"))]


@pytest.mark.parametrize("module", ENVIRONMENT)
def test_the_environment_knows_nothing_of_networks(module):
    assert not [n for n, _ in _project(MODULES[module]) if _is(n, NETWORKS + ("config",))]


@pytest.mark.parametrize("module", sorted(PROJECT))
def test_every_module_imports_at_the_top_of_its_file(module):
    inner = [n for n, top in MODULES[module] if not top and n.split(".")[0] not in OPTIONAL]
    assert not inner, f"{module} imports {inner} inside a function: the file's header should show its dependencies"


def test_the_core_has_no_import_cycle():
    graph = {m: {n for n, _ in _project(MODULES[m])} & PROJECT for m in PROJECT if not _is(m, TOOLING)}
    done, path = set(), []

    def visit(m):
        if m in path:
            raise AssertionError("import cycle: " + " -> ".join(path[path.index(m):] + [m]))
        if m in done:
            return
        path.append(m)
        for n in sorted(graph.get(m, ())):
            visit(n)
        path.pop()
        done.add(m)

    for m in sorted(graph):
        visit(m)
