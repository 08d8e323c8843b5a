#!/usr/bin/env bash
# Vendor the pages' front-end files from the npm registry: YASGUI (the SPARQL editor of the
# /sparql page) into app/api/static/yasgui/, Leaflet (the map at /) into app/api/static/leaflet/,
# and the map's coastline into app/api/static/map/coastline/: world-atlas land polygons (TopoJSON)
# turned here, by topojson-client in node, into a small GeoJSON of the Gulf region, so the page
# needs no TopoJSON code and no tile server. The copied files are committed: the service never
# fetches them at run time. To update, change a version below, run this script, look at the pages
# and commit.
#
#   scripts/vendor_frontend.sh     # needs npm, node and tar; writes only the three folders above
set -euo pipefail

YASGUI_PACKAGE="@zazuko/yasgui"
YASGUI_VERSION="4.6.2"
# @zazuko/yasgui is MIT (its package.json) but ships no licence file; the project it continues,
# @triply/yasgui, publishes the MIT text, so that file is copied from its last release.
LICENSE_PACKAGE="@triply/yasgui"
LICENSE_VERSION="4.2.28"
LEAFLET_VERSION="1.9.4"
ATLAS_VERSION="2.0.2"
TOPOJSON_VERSION="3.1.0"
# The coastline's box (west south east north, degrees) and its coordinates' decimals: 0.01 degree
# is about 1 km, finer than a screen pixel at the zoom levels the map allows.
COAST_BOX=(-100 15 -74 35)
COAST_DIGITS=2

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
static="$repo/app/api/static"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

# npm pack fetches the published tarball itself, without running any install scripts.
unpack() {
    local spec="$1" into="$2" tarball
    tarball="$(cd "$work" && npm pack --silent "$spec")"
    mkdir -p "$into"
    tar -xzf "$work/$tarball" -C "$into" --strip-components=1
}

check_version() {
    local folder="$1" package="$2" version="$3" got
    got="$(node -p "require('$folder/package.json').version")"
    if [ "$got" != "$version" ]; then
        echo "expected $package $version, the registry gave $got" >&2
        exit 1
    fi
}

integrity_of() { (cd "$work" && npm view "$1" dist.integrity); }

unpack "$YASGUI_PACKAGE@$YASGUI_VERSION" "$work/yasgui"
unpack "$LICENSE_PACKAGE@$LICENSE_VERSION" "$work/license"
unpack "leaflet@$LEAFLET_VERSION" "$work/leaflet"
unpack "world-atlas@$ATLAS_VERSION" "$work/atlas"
unpack "topojson-client@$TOPOJSON_VERSION" "$work/topojson"
check_version "$work/yasgui" "$YASGUI_PACKAGE" "$YASGUI_VERSION"
check_version "$work/leaflet" leaflet "$LEAFLET_VERSION"
check_version "$work/atlas" world-atlas "$ATLAS_VERSION"
check_version "$work/topojson" topojson-client "$TOPOJSON_VERSION"

# YASGUI: the built script and style sheet.
yasgui="$static/yasgui"
rm -rf "$yasgui"
mkdir -p "$yasgui"
cp "$work/yasgui/build/yasgui.min.js" "$work/yasgui/build/yasgui.min.css" "$yasgui/"
cp "$work/license/LICENSE.txt" "$yasgui/LICENSE"
cat >"$yasgui/VERSION" <<END_VERSION
$YASGUI_PACKAGE $YASGUI_VERSION
integrity $(integrity_of "$YASGUI_PACKAGE@$YASGUI_VERSION")
LICENSE: MIT, the text from $LICENSE_PACKAGE $LICENSE_VERSION (LICENSE.txt)
written by scripts/vendor_frontend.sh
END_VERSION

# Leaflet: the built script and style sheet, the images the style sheet names, its licence.
leaflet="$static/leaflet"
rm -rf "$leaflet"
mkdir -p "$leaflet/images"
cp "$work/leaflet/dist/leaflet.js" "$work/leaflet/dist/leaflet.css" "$leaflet/"
cp "$work/leaflet/dist/images/"*.png "$leaflet/images/"
cp "$work/leaflet/LICENSE" "$leaflet/LICENSE"
cat >"$leaflet/VERSION" <<END_VERSION
leaflet $LEAFLET_VERSION
integrity $(integrity_of "leaflet@$LEAFLET_VERSION")
LICENSE: BSD-2-Clause (LICENSE)
written by scripts/vendor_frontend.sh
END_VERSION

# The coastline: world-atlas land-10m (Natural Earth 1:10m land) clipped to the box. Each ring is
# cut by the box's four edges (Sutherland-Hodgman, exact for a rectangle), so the continent's
# polygon keeps its Gulf coast only, not all of the Americas.
cat >"$work/coastline.cjs" <<'END_SCRIPT'
const fs = require("fs");
const [, , topojsonClient, atlasFile, out, digits, ...edges] = process.argv;
const topojson = require(topojsonClient);
const [west, south, east, north] = edges.map(Number);
const scale = 10 ** Number(digits);
const topology = JSON.parse(fs.readFileSync(atlasFile, "utf8"));
const land = topojson.feature(topology, topology.objects.land);
const shapes = land.type === "FeatureCollection" ? land.features.map((f) => f.geometry) : [land.geometry];

function cut(a, b, axis, value) {
  const t = (value - a[axis]) / (b[axis] - a[axis]);
  const p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
  p[axis] = value;
  return p;
}
const sides = [
  [(p) => p[0] >= west, 0, west],
  [(p) => p[0] <= east, 0, east],
  [(p) => p[1] >= south, 1, south],
  [(p) => p[1] <= north, 1, north],
];
function clipRing(ring) {
  let points = ring.slice(0, -1);
  for (const [inside, axis, value] of sides) {
    const kept = [];
    points.forEach((cur, i) => {
      const prev = points[(i + points.length - 1) % points.length];
      if (inside(cur) !== inside(prev)) kept.push(cut(prev, cur, axis, value));
      if (inside(cur)) kept.push(cur);
    });
    points = kept;
    if (!points.length) return null;
  }
  const rounded = [];
  for (const p of points) {
    const q = [Math.round(p[0] * scale) / scale, Math.round(p[1] * scale) / scale];
    const last = rounded[rounded.length - 1];
    if (!last || last[0] !== q[0] || last[1] !== q[1]) rounded.push(q);
  }
  if (rounded.length < 3) return null;
  rounded.push(rounded[0]);
  return rounded;
}
const polygons = [];
for (const shape of shapes) {
  const list = shape.type === "Polygon" ? [shape.coordinates] : shape.type === "MultiPolygon" ? shape.coordinates : [];
  for (const rings of list) {
    const outer = clipRing(rings[0]);
    if (outer) polygons.push([outer, ...rings.slice(1).map(clipRing).filter(Boolean)]);
  }
}
fs.writeFileSync(out, JSON.stringify({
  type: "FeatureCollection",
  bbox: [west, south, east, north],
  features: [{ type: "Feature", id: "land", properties: { name: "land" },
    geometry: { type: "MultiPolygon", coordinates: polygons } }],
}));
END_SCRIPT
coast="$static/map/coastline"
rm -rf "$coast"
mkdir -p "$coast"
node "$work/coastline.cjs" "$work/topojson/dist/topojson-client.js" "$work/atlas/land-10m.json" \
    "$coast/gulf.geojson" "$COAST_DIGITS" "${COAST_BOX[@]}"
cp "$work/atlas/LICENSE" "$coast/LICENSE"
cat >"$coast/VERSION" <<END_VERSION
world-atlas $ATLAS_VERSION land-10m.json (Natural Earth 1:10m land, public domain)
integrity $(integrity_of "world-atlas@$ATLAS_VERSION")
converted by topojson-client $TOPOJSON_VERSION
integrity $(integrity_of "topojson-client@$TOPOJSON_VERSION")
clipped to lon ${COAST_BOX[0]}..${COAST_BOX[2]}, lat ${COAST_BOX[1]}..${COAST_BOX[3]}, rounded to $COAST_DIGITS decimals
LICENSE: ISC (world-atlas LICENSE); topojson-client (ISC) only ran here, none of it is copied
written by scripts/vendor_frontend.sh
END_VERSION

for folder in "$yasgui" "$leaflet" "$coast"; do
    echo "vendored into ${folder#"$repo"/}:"
    find "$folder" -type f | sort | while read -r f; do
        printf '  %-28s %9d bytes\n' "${f#"$folder"/}" "$(wc -c <"$f")"
    done
done
