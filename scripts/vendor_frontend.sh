#!/usr/bin/env bash
# Vendor YASGUI (the SPARQL editor of the /sparql page) from the npm registry into
# app/api/static/yasgui/. The copied files are committed: the service never fetches them at run
# time. To update, change YASGUI_VERSION, run this script, look at the page and commit.
#
#   scripts/vendor_frontend.sh            # needs npm and tar; writes only app/api/static/yasgui/
set -euo pipefail

YASGUI_PACKAGE="@zazuko/yasgui"
YASGUI_VERSION="4.6.2"
# @zazuko/yasgui is MIT (its package.json) but ships no licence file; the project it continues,
# @triply/yasgui, publishes the MIT text, so that file is copied from its last release.
LICENSE_PACKAGE="@triply/yasgui"
LICENSE_VERSION="4.2.28"

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dest="$repo/app/api/static/yasgui"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

# npm pack fetches the published tarball itself, without running any install scripts.
unpack() {
    local spec="$1" into="$2" tarball
    tarball="$(cd "$work" && npm pack --silent "$spec")"
    mkdir -p "$into"
    tar -xzf "$work/$tarball" -C "$into" --strip-components=1
}

unpack "$YASGUI_PACKAGE@$YASGUI_VERSION" "$work/yasgui"
unpack "$LICENSE_PACKAGE@$LICENSE_VERSION" "$work/license"

got="$(node -p "require('$work/yasgui/package.json').version")"
if [ "$got" != "$YASGUI_VERSION" ]; then
    echo "expected $YASGUI_PACKAGE $YASGUI_VERSION, the registry gave $got" >&2
    exit 1
fi
integrity="$(cd "$work" && npm view "$YASGUI_PACKAGE@$YASGUI_VERSION" dist.integrity)"

rm -rf "$dest"
mkdir -p "$dest"
cp "$work/yasgui/build/yasgui.min.js" "$work/yasgui/build/yasgui.min.css" "$dest/"
cp "$work/license/LICENSE.txt" "$dest/LICENSE"
cat >"$dest/VERSION" <<EOF
$YASGUI_PACKAGE $YASGUI_VERSION
integrity $integrity
LICENSE: MIT, the text from $LICENSE_PACKAGE $LICENSE_VERSION (LICENSE.txt)
written by scripts/vendor_frontend.sh
EOF

echo "vendored $YASGUI_PACKAGE $YASGUI_VERSION into ${dest#"$repo"/}:"
for f in "$dest"/*; do
    printf '  %-16s %9d bytes\n' "$(basename "$f")" "$(wc -c <"$f")"
done
