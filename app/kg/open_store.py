"""The store WAITR_STORE_URL names, opened: the embedded one or a remote SPARQL server."""

from app.errors import InvalidRequestError
from app.kg.namespace import BASE_IRI
from app.kg.remote import RemoteStore
from app.kg.store import EmbeddedStore


def open_store(
    url: str,
    *,
    base_iri: str = BASE_IRI,
    query_url: str | None = None,
    update_url: str | None = None,
    gsp_url: str | None = None,
) -> "EmbeddedStore | RemoteStore":
    """The store WAITR_STORE_URL names: oxigraph:PATH (on disk), memory:, or http(s)://."""
    if url == "memory:":
        return EmbeddedStore(None, base_iri=base_iri)
    if url.startswith("oxigraph:"):
        return EmbeddedStore(url.removeprefix("oxigraph:"), base_iri=base_iri)
    if url.startswith(("http://", "https://")):
        return RemoteStore(
            url, base_iri=base_iri, query_url=query_url, update_url=update_url, gsp_url=gsp_url
        )
    raise InvalidRequestError(
        f"WAITR_STORE_URL {url!r}: expected oxigraph:PATH, memory: or an http(s):// URL"
    )


def open_configured_store(settings):
    """The store the settings name (WAITR_STORE_URL and its endpoints)."""
    return open_store(
        settings.store_url,
        base_iri=settings.base_iri,
        query_url=settings.store_query_url,
        update_url=settings.store_update_url,
        gsp_url=settings.store_gsp_url,
    )
