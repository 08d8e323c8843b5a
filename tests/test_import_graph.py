"""House rule: no module of app/ imports itself through others, even from inside a function
(where a loop hides until it is called)."""

import ast
from pathlib import Path

import networkx as nx

APP = Path(__file__).resolve().parent.parent / "app"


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
    assert {"app.kg.store", "app.kg.remote", "app.kg.open_store", "app.planning"} <= set(graph)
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


def test_the_ingest_imports_nothing_of_the_api():
    # The routes of app.api.ingest call down into the ingest's worker and job store.
    graph = module_graph()
    upward = [
        (a, b) for a, b in graph.edges if a.startswith("app.ingest") and b.startswith("app.api")
    ]
    assert upward == []


def test_the_ingest_imports_nothing_of_the_reservations():
    # Ingest jobs are kept by app.ingest.job_store; app.reservations keeps plans and holds.
    graph = module_graph()
    holds = [
        (a, b) for a, b in graph.edges if a.startswith("app.ingest") and b == "app.reservations"
    ]
    assert holds == []
