#!/usr/bin/env bash
# Builds the docs (warnings are errors) and screenshots their main pages in headless Chromium, to look at:
#   bash scripts/docs_screenshots.sh [OUT_DIR]     (default docs/_build/screenshots; Debian: apt-get install chromium)
# Each page is shot at a desktop width (1280 px) and a phone width (412 px), tall enough for its first screens.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-docs/_build/screenshots}"
html=docs/_build/html
python -m sphinx -W --keep-going -q -b html docs "$html"
mkdir -p "$out"
chromium="$(command -v chromium || command -v chromium-browser)"
profile="$(mktemp -d)"
trap 'rm -rf "$profile"' EXIT
for page in index modules/symvd_sac modules/policies guide/environments results/seven_task results/groups; do
  for size in 1280,2400 412,2400; do
    name="${page//\//_}_${size%%,*}.png"
    "$chromium" --headless --no-sandbox --disable-gpu --disable-background-networking --disable-component-update \
      --disable-sync --no-first-run --hide-scrollbars --user-data-dir="$profile" --window-size="$size" \
      --screenshot="$out/$name" "file://$PWD/$html/$page.html" 2>/dev/null
    echo "$out/$name"
  done
done
