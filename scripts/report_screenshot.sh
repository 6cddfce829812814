#!/usr/bin/env bash
# Regenerates docs/report-first-screen.png: the report's first screen in headless Chromium.
set -euo pipefail
out=${1:-fesknee-report}
[ -f "$out/index.html" ] || fesknee reproduce --out "$out"
profile=$(mktemp -d)
chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run --disable-background-networking --host-resolver-rules="MAP * ~NOTFOUND , EXCLUDE 127.0.0.1" \
  --disable-component-update --disable-sync --user-data-dir="$profile" --window-size=1280,1000 \
  --virtual-time-budget=15000 --screenshot="$(pwd)/docs/report-first-screen.png" "file://$(realpath "$out")/index.html"
rm -rf "$profile"
