"""Where HYCOM data comes from: a local file (and, to come, folders, URLs and OPeNDAP)."""

from app.ingest.hycom import HycomData, open_hycom


def open_source(
    source: str,
    *,
    event_variable: str | None = None,
    depth_index: int = 0,
    max_load_bytes: int = 8 * 1024**3,
) -> HycomData:
    """Open any supported HYCOM source, validated, as HycomData."""
    return open_hycom(
        source,
        event_variable=event_variable,
        depth_index=depth_index,
        max_load_bytes=max_load_bytes,
    )
