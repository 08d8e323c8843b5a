"""The OpenAPI schema's additions: security, the errors of every operation, the SPARQL protocols.

Security: the bearer scheme, each operation's role and its 401/403. Errors: 413 for bodies over
their limit, 400 for a JSON body that cannot be read, 503 when the store or database is down.
/sparql and /graph-store read the raw request (one route serves queries and updates, in three
encodings), so FastAPI cannot see their parameters, bodies and media types: they are described
here, from the tables the handlers themselves use.
"""

from fastapi import FastAPI

from app.api.graph_store import READERS
from app.api.schemas import ErrorOut
from app.api.security import PUBLIC, ROUTE_ROLES
from app.api.sparql import FORM_MEDIA, GRAPHS, QUERY_MEDIA, SOLUTIONS, UPDATE_MEDIA

BEARER = {"bearerAuth": {"type": "http", "scheme": "bearer", "description": "an API key"}}
# /sparql decides in its handler: queries need analyst, updates admin; the bare page is public.
SPARQL_ROLES = "a query needs the analyst role, an update admin; the bare page is public"
# The process answers /healthz from memory: it needs neither the store nor the database.
# /metrics leaves out only its database gauge when the database does not answer.
NEEDS_NOTHING = {"/healthz", "/metrics"}

# A plan the schema's readers can send as it is (the demo data and tests' data cover it).
PLAN_EXAMPLE = {
    "agents": [{"id": "auv-1", "position": {"lat": 25.5, "lon": -86.5}, "speed_mps": 1.0}],
    "planner": "waitr",
    "horizon": 2,
}

TEXT = {"type": "string"}
IRIS = {"type": "array", "items": {"type": "string", "format": "iri"}}
TIMEOUT = {"type": "number", "exclusiveMinimum": 0}


def _error(description: str) -> dict:
    ref = {"$ref": f"#/components/schemas/{ErrorOut.__name__}"}
    return {"description": description, "content": {"application/json": {"schema": ref}}}


def _param(name: str, schema: dict, description: str, **extra) -> dict:
    return {"name": name, "in": "query", "schema": schema, "description": description, **extra}


def _media(types) -> dict:
    """Content of any of these media types, in the order of the handler's table."""
    return {media: {"schema": {}} for media in dict.fromkeys(types)}


SPARQL_PARAMETERS = {
    "query": _param("query", TEXT, "a SPARQL query (GET only, or in a form body)"),
    "update": _param("update", TEXT, "a SPARQL update: by POST only (a GET with one is a 405)"),
    **{
        name: _param(name, IRIS, f"{what} (the SPARQL 1.1 Protocol dataset)", explode=True)
        for name, what in (
            ("default-graph-uri", "a graph of the default graph, for queries"),
            ("named-graph-uri", "a named graph, for queries"),
            ("using-graph-uri", "a graph of the default graph, for updates"),
            ("using-named-graph-uri", "a named graph, for updates"),
        )
    },
    "format": _param("format", TEXT, "a result format by name (json, csv, turtle...) or type"),
    # Empty: the service's deadline (clients send the form's empty field).
    "timeout": _param(
        "timeout",
        TIMEOUT,
        "seconds: lowers the service's deadline, never raises it",
        allowEmptyValue=True,
    ),
}
SPARQL_GET = ["query", "update", "default-graph-uri", "named-graph-uri", "format", "timeout"]
SPARQL_POST = [
    "default-graph-uri",
    "named-graph-uri",
    "using-graph-uri",
    "using-named-graph-uri",
    "format",
    "timeout",
]
SPARQL_FORM = {
    "type": "object",
    "properties": {
        "query": TEXT,
        "update": TEXT,
        **{name: IRIS for name in SPARQL_POST if name.endswith("-uri")},
        "format": TEXT,
        "timeout": TIMEOUT,
    },
}
# Results: SPARQL results, RDF for CONSTRUCT/DESCRIBE and the service description, or YASGUI.
SPARQL_RESULTS = [
    *(media for media, _ in SOLUTIONS),
    *(media for media, _ in GRAPHS),
    "text/html",
]

GRAPH_PARAMETERS = [
    _param("graph", {"type": "string", "format": "iri"}, "the graph's IRI (or give ?default)"),
    # Any value: the protocol's ?default is a bare name, and only its presence counts.
    _param("default", {}, "the default graph (instead of ?graph)", allowEmptyValue=True),
]


def complete_schema(app: FastAPI) -> None:
    """Make app.openapi() describe who may call each operation and every answer it may give."""
    plain = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = plain()
        schema.setdefault("components", {}).setdefault("securitySchemes", {}).update(BEARER)
        for path, operations in schema["paths"].items():
            for method, operation in operations.items():
                _document_protocol(operation, method.upper(), path)
                _document_errors(operation, method.upper(), path)
                _document(operation, method.upper(), path)
        plans = schema["paths"]["/v1/plans"]["post"]["requestBody"]["content"]["application/json"]
        plans.setdefault("example", PLAN_EXAMPLE)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi


def _document_protocol(operation: dict, method: str, path: str) -> None:
    """The parameters, bodies and media types of the SPARQL protocols' operations."""
    if path == "/sparql":
        names = SPARQL_GET if method == "GET" else SPARQL_POST
        operation["parameters"] = [SPARQL_PARAMETERS[name] for name in names]
        operation["responses"]["200"]["content"] = _media(SPARQL_RESULTS)
        if method == "POST":
            content = {QUERY_MEDIA: {"schema": TEXT}, UPDATE_MEDIA: {"schema": TEXT}}
            content[FORM_MEDIA] = {"schema": SPARQL_FORM}
            operation["requestBody"] = {"required": True, "content": content}
        else:
            # A query in the URL can be as long as a POSTed one; the limit is the same.
            operation["responses"].setdefault("413", _error("the query is over its length limit"))
    elif path == "/graph-store":
        operation["parameters"] = GRAPH_PARAMETERS
        if method in ("GET", "HEAD"):
            operation["responses"]["200"]["content"] = _media(media for media, _ in GRAPHS)
        if method in ("PUT", "POST"):
            # JSON-LD is JSON of any shape; the other formats are text.
            content = {media: {"schema": {} if "json" in media else TEXT} for media in READERS}
            operation["requestBody"] = {"required": True, "content": content}


def _document_errors(operation: dict, method: str, path: str) -> None:
    """The errors any operation of its kind may answer, whatever its route says."""
    responses = operation.setdefault("responses", {})
    if method in ("POST", "PUT", "PATCH"):
        responses.setdefault("413", _error("the request body is over its configured limit"))
    if "application/json" in operation.get("requestBody", {}).get("content", {}):
        # Bytes that are not UTF-8 cannot even be parsed as JSON (malformed JSON is a 422).
        responses.setdefault("400", _error("the body cannot be read as JSON"))
    if path not in NEEDS_NOTHING:
        responses.setdefault("503", _error("the store or the database does not answer"))


def _document(operation: dict, method: str, path: str) -> None:
    """Add one operation's security requirement, role note and auth errors."""
    role = ROUTE_ROLES.get((method, path), "admin")
    responses = operation["responses"]
    if path == "/sparql":
        note = SPARQL_ROLES
    elif role is PUBLIC:
        operation["security"] = []
        return
    else:
        note = f"needs the {role} role (or above)"
    # Optional auth ({}): with no keys configured the service is open.
    operation["security"] = [{"bearerAuth": []}, {}]
    operation["description"] = f"{operation.get('description', '')}\n\nAccess: {note}.".strip()
    responses.setdefault("401", _error("no API key, or an unknown or revoked one"))
    responses.setdefault("403", _error("the key's role is too low, or the plan is another's"))
