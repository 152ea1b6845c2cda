"""The experiment modules' layering: no import cycle, sweeps never import tuning, reports no cli;
the public names of ``quadjax.sweeps`` as before the package; fingerprints of existing configs.

Oracles: the import graph read from the source (the AST of every ``quadjax/**/*.py``, imports
inside functions included), checked itself on a made-up package with a lazy cycle; the names and
fingerprints the single-module ``quadjax/sweeps.py`` had (recorded from it).
"""

import ast
import pathlib

import pytest

import quadjax
from quadjax import sweeps

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: the public names of ``quadjax/sweeps.py`` before it became a package (``__all__`` first)
PUBLIC_BEFORE = [
    "SweepConfig", "Draw", "parse_config", "sweep", "load_sweep", "run_table", "estimate_memory",
    "estimate_seconds", "check_size", "MAX_RUNS", "DISTRIBUTIONS",
    "load_table", "base_value", "PREDICTIONS", "FLEET_NAMES", "FLEET_VEHICLE_METRICS",
    "FLEET_METRIC_NAMES", "fleet_lane_metrics", "CHUNK_RETRIES", "compile_cache_options",
    "compute_chunk",
]

#: ``parse_config(path).fingerprint()`` of the repository's sweep configs, by the single module
FINGERPRINTS = {
    "experiments/claims_map.toml": "5f9efaef5396745e",
    "experiments/lag_study_aware.toml": "633f1b28cc94ce8e",
    "experiments/lag_study_unaware.toml": "4b8e18ad04ceb277",
    "experiments/sweep_example.toml": "3d4fdf40572e4f4a",
}
#: two configs written here, by the single module as well
TINY = dict(
    scenario="landing_l1_ge", duration=0.05, horizon=[3], samples=2, seed=7, chunk=3,
    init_iters=2, grid=dict(rho=[4.0, 8.6]),
    monte_carlo=dict(start_offset={"normal": [0.0, 0.1], "axes": "xy"},
                     speed={"normal": [1.0, 0.05], "relative": True}),
)
FLEET = dict(scenario="landing_l1_ge", duration=0.05, horizon=3, samples=2, seed=1, chunk=2,
             init_iters=2, fleet=2, grid=dict(separation=[0.3, 0.4]))


def import_graph(root: pathlib.Path, package: str = "quadjax") -> dict:
    """``{module: {imported module of the package: "top" or "lazy"}}`` from the source.

    ``from a import b`` is an edge to ``a.b`` when that is a module, else to ``a``; an import
    inside a function is ``"lazy"`` (it is a dependency all the same: a cycle through it is a
    cycle). A module's own ancestors (packages run before it anyway) are not edges."""
    files = {}
    for path in (root / package).rglob("*.py"):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        files[".".join(parts)] = path
    graph = {}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        here = mod.split(".") if is_pkg else mod.split(".")[:-1]
        edges = {}

        def add(target, lazy, mod=mod, edges=edges):
            if target in files and target != mod and not mod.startswith(target + "."):
                edges[target] = "lazy" if lazy else edges.get(target, "top")

        def visit(node, lazy, here=here, add=add):
            for child in ast.iter_child_nodes(node):
                inner = lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
                if isinstance(child, ast.ImportFrom):
                    if child.level:
                        base = here[: len(here) - child.level + 1]
                        target = ".".join(base + ([child.module] if child.module else []))
                    else:
                        target = child.module or ""
                    for alias in child.names:
                        full = f"{target}.{alias.name}"
                        add(full if full in files else target, inner)
                elif isinstance(child, ast.Import):
                    for alias in child.names:
                        add(alias.name, inner)
                visit(child, inner)

        visit(ast.parse(path.read_text()), False)
        graph[mod] = edges
    return graph


def reachable(graph, start) -> set:
    seen, todo = set(), [start]
    while todo:
        for n in graph.get(todo.pop(), {}):
            if n not in seen:
                seen.add(n)
                todo.append(n)
    return seen


def test_the_graph_finds_a_lazy_cycle(tmp_path):
    """The oracle's own check: the cycle ``quadjax/sweeps.py`` and ``tuning.py`` had (each
    importing the other inside a function) is found; a submodule importing its sibling through
    its package (``from . import store``) is not a cycle with the package."""
    pkg = tmp_path / "quadjax"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("from .sweeps import sweep\nfrom .tuning import tune\n")
    (pkg / "sweeps.py").write_text("def sweep():\n    from .tuning import load_weights\n")
    (pkg / "tuning.py").write_text("def tune():\n    from .sweeps import load_table\n")
    (pkg / "sub" / "__init__.py").write_text("from .run import go\n")
    (pkg / "sub" / "run.py").write_text("from . import store\n\ndef go():\n    pass\n")
    (pkg / "sub" / "store.py").write_text("import json\n")
    graph = import_graph(tmp_path)
    assert graph["quadjax.sweeps"] == {"quadjax.tuning": "lazy"}
    assert "quadjax.sweeps" in reachable(graph, "quadjax.tuning")
    assert graph["quadjax.sub.run"] == {"quadjax.sub.store": "top"}
    assert "quadjax.sub" not in reachable(graph, "quadjax.sub.run")


def test_experiment_modules_have_no_import_cycle():
    graph = import_graph(ROOT)
    ours = [m for m in graph if m.startswith("quadjax.sweeps")]
    assert {"quadjax.sweeps.config", "quadjax.sweeps.plan", "quadjax.sweeps.run",
            "quadjax.sweeps.store", "quadjax.sweeps.weights"} <= set(ours)
    ours += ["quadjax.tuning", "quadjax.reports", "quadjax.cli"]
    for m in ours:
        assert m not in reachable(graph, m), f"{m} imports itself through {sorted(graph[m])}"
    for m in ours:
        if m.startswith("quadjax.sweeps"):
            assert "quadjax.tuning" not in reachable(graph, m), m
    assert "quadjax.cli" not in reachable(graph, "quadjax.reports")
    assert "quadjax.cli" not in reachable(graph, "quadjax.tuning")
    # the schema modules import no executor: the tune config reads its file through them
    for m in ("quadjax.sweeps.config", "quadjax.sweeps.weights"):
        assert not {"quadjax.sweeps.run", "quadjax.sweeps.store"} & reachable(graph, m), m


def test_no_private_name_is_imported_across_the_experiment_modules():
    for path in [*(ROOT / "quadjax" / "sweeps").glob("*.py"), ROOT / "quadjax" / "tuning.py",
                 ROOT / "quadjax" / "reports.py", ROOT / "quadjax" / "cli.py"]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                private = [a.name for a in node.names if a.name.startswith("_")
                           and a.name != "__version__"]
                assert not private, f"{path.name} imports {private} from {node.module}"


def test_public_names_are_those_of_the_single_module():
    assert sweeps.__all__ == PUBLIC_BEFORE[:11]
    for name in PUBLIC_BEFORE:
        assert hasattr(sweeps, name), name
    assert quadjax.sweep is sweeps.sweep is sweeps.run.sweep
    assert quadjax.load_sweep is sweeps.load_sweep is sweeps.store.load_sweep
    assert quadjax.SweepConfig is sweeps.SweepConfig is sweeps.config.SweepConfig
    from quadjax import tuning

    assert tuning.load_table is sweeps.load_table and tuning.base_value is sweeps.base_value
    assert quadjax.load_weights is tuning.load_weights is sweeps.weights.load_weights
    assert tuning.TUNABLE is sweeps.weights.TUNABLE
    assert sweeps.compute_chunk.__module__ == "quadjax.sweeps.run"  # what a Dask worker imports


@pytest.mark.parametrize("path", sorted(FINGERPRINTS))
def test_fingerprints_of_the_repository_configs_are_unchanged(path):
    assert sweeps.parse_config(ROOT / path).fingerprint() == FINGERPRINTS[path]


def test_fingerprints_of_small_configs_are_unchanged():
    assert sweeps.parse_config(TINY).fingerprint() == "ae91b9f9afa49c08"
    assert sweeps.parse_config(FLEET).fingerprint() == "fd8e23ae28035d69"
