"""The experiment modules' layering: no import cycle, sweeps never import tuning, reports no cli;
the public names of ``quadjax.sweeps`` as before the package; fingerprints of existing configs
(private names across modules: ``tests/test_layering.py``, for every module).

Oracles: the import graph read from the source (the AST of every ``quadjax/**/*.py``, imports
inside functions included), checked itself on a made-up package with a lazy cycle; the names and
fingerprints the single-module ``quadjax/sweeps.py`` had (recorded from it).
"""

import pathlib

import pytest
from test_layering import import_graph as layered_import_graph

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
    "quadjax/examples/sweep_example.toml": "3d4fdf40572e4f4a",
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


def import_graph(root: pathlib.Path) -> dict:
    """``{module: {imported module of the package: "top" or "lazy"}}``: the graph of
    ``tests/test_layering.py`` (read from the source; an import inside a function is ``"lazy"``,
    a dependency all the same), by module."""
    mods, edges = layered_import_graph(root)
    graph = {m: {} for m in mods}
    for (a, b), uses in edges.items():
        graph[a][b] = "top" if any(not lazy for *_, lazy in uses) else "lazy"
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
