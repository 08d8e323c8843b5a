"""House rule: no module of app/ imports itself through others, even from inside a function
(where a loop hides until it is called)."""

import ast
import subprocess
import sys
from pathlib import Path

import networkx as nx

APP = Path(__file__).resolve().parent.parent / "app"


def within(module: str, *packages: str) -> bool:
    """Whether module is one of packages or inside one."""
    return any(module == p or module.startswith(p + ".") for p in packages)


def edges_into(sources: tuple[str, ...], targets: tuple[str, ...]) -> list[tuple[str, str]]:
    """Imports from a module within sources of a module within targets."""
    return [(a, b) for a, b in module_graph().edges if within(a, *sources) and within(b, *targets)]


def module_graph() -> nx.DiGraph:
    """Every app module, and an edge to each app module it imports, wherever the import is."""
    modules = {}
    for path in APP.rglob("*.py"):
        parts = path.relative_to(APP.parent).with_suffix("").parts
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = nx.DiGraph()
    graph.add_nodes_from(modules)
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("app"):
                for alias in node.names:
                    named = f"{node.module}.{alias.name}"
                    graph.add_edge(name, named if named in modules else node.module)
            elif isinstance(node, ast.Import):
                graph.add_edges_from((name, a.name) for a in node.names if a.name in modules)
    return graph


def test_the_graph_covers_the_tree():
    graph = module_graph()
    assert {"app.kg.store", "app.kg.remote", "app.kg.open_store", "app.planning.service"} <= set(
        graph
    )
    assert graph.has_edge("app.kg.open_store", "app.kg.remote")


def test_no_module_imports_itself_through_others():
    graph = module_graph()
    graph.remove_edges_from(nx.selfloop_edges(graph))
    loops = [sorted(c) for c in nx.strongly_connected_components(graph) if len(c) > 1]
    assert loops == []


def test_the_graph_layer_imports_nothing_of_the_ingest():
    # The ingest writes the graph (app.ingest.rdf, app.ingest.state) through app.kg, never
    # the other way round.
    graph = module_graph()
    upward = [
        (a, b) for a, b in graph.edges if a.startswith("app.kg") and b.startswith("app.ingest")
    ]
    assert upward == []


def test_nothing_below_the_http_layer_imports_it():
    # The service, the graph, the ingest and the planner serve the API and the CLI; only
    # app.main, which puts the application together, and the API itself import app.api.
    graph = module_graph()
    upward = [
        (a, b)
        for a, b in graph.edges
        if within(b, "app.api") and not within(a, "app.api", "app.main")
    ]
    assert upward == []


# What each part of app/ may import of the others (its __init__ docstring says why). The
# leaves (errors, config, geo, land, water, memory, lru, periodic, logs, metrics) import
# nothing of app.
LEAVES = {
    "app.errors",
    "app.config",
    "app.geo",
    "app.land",
    "app.water",
    "app.memory",
    "app.lru",
    "app.periodic",
    "app.logs",
    "app.metrics",
}
MAY_IMPORT = {
    "app.planner": {"app.errors", "app.geo"},
    "app.db": {"app.errors"},
    "app.auth": {"app.db", "app.errors"},
    "app.holds": {"app.db", "app.errors"},
    "app.kg": {"app.errors", "app.geo", "app.lru", "app.planner"},
    "app.ingest": {
        "app.config",
        "app.db",
        "app.errors",
        "app.geo",
        "app.kg",
        "app.land",
        "app.memory",
        "app.metrics",
        "app.water",
    },
    "app.evaluation": {
        "app.config",
        "app.errors",
        "app.geo",
        "app.ingest",
        "app.kg",
        "app.land",
        "app.planner",
    },
    "app.demo": {"app.config", "app.ingest", "app.kg"},
    # Not app.land: the service places agents on the data set's own water (app.water).
    "app.planning": (LEAVES - {"app.land"})
    | {"app.auth", "app.db", "app.holds", "app.ingest", "app.kg", "app.planner"},
}
ENTRY_POINTS = {"app.api", "app.main", "app.cli"}


def part(module: str) -> str:
    """The part of app/ a module belongs to: its package, or the top-level module itself."""
    return ".".join(module.split(".")[:2])


def test_each_part_imports_only_what_it_may():
    graph = module_graph()
    parts = {part(m) for m in graph}
    assert parts <= LEAVES | set(MAY_IMPORT) | ENTRY_POINTS | {"app"}, "a new part: rule it"
    bad = sorted(
        (a, b)
        for a, b in graph.edges
        if part(a) != part(b)
        and (
            (part(a) in LEAVES)
            or (part(a) in MAY_IMPORT and part(b) not in MAY_IMPORT[part(a)])
            or (part(a) in {"app.api", "app.main"} and part(b) == "app.cli")
            or (part(a) == "app.api" and part(b) == "app.main")
        )
    )
    assert bad == []


def test_the_service_starts_without_the_readers_solvers_or_networkx():
    """`import app.main` leaves the netCDF readers, the MILP solver and networkx unloaded: they
    cost a second of start-up and 70 MB in every replica, and load when an ingest, an optimum
    or a DiGraph is asked for."""
    heavy = ("xarray", "netCDF4", "pandas", "scipy.optimize", "networkx")
    probe = f"import sys, app.main; print(*[m for m in {heavy!r} if m in sys.modules])"
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, cwd=APP.parent, check=True
    )
    assert done.stdout.split() == []
