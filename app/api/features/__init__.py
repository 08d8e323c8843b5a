"""The GeoJSON features of the knowledge graph (/v1/waypoints, /v1/datasets, /v1/frames,
/v1/hazards, /v1/events, /v1/pathlet, and plans as GeoJSON), in three modules that import
one way only: schemas (the pydantic response models, GeoJSONResponse and the GEOJSON media
type; it imports nothing of app), builders (the functions that query the store and build each
collection as a plain dict, and the checks they share such as parse_bbox and pick_frame; they
may import app.kg, app.planner, app.errors and app.api.schemas, never routes), and routes (the
APIRouter, its query parameters and error entries, and the OpenAPI helpers geojson_content and
document_geojson; it may import schemas, builders and app.api.deps). Other interfaces (OGC API
- Features, the plan routes) import the builders and schemas from their modules: this file
re-exports nothing.
"""
