#!/usr/bin/env bash
# The dependency floors of setup.cfg: builds the wheel from the checkout, installs it with its zoo extra into a fresh
# virtual environment (no system site packages; CPU PyTorch first) with every floor pinned (scripts/floors.txt, a
# pip constraints file), checks that pip installed exactly the pins, and runs the smoke subset (scripts/smoke.py)
# from outside the checkout.
#   bash scripts/check_floors.sh [WORK_DIR]    (default: a temporary folder, removed afterwards)
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="${1:-$(mktemp -d)}"
[ $# -ge 1 ] || trap 'rm -rf "$work"' EXIT
mkdir -p "$work"
source "$repo/scripts/wheel_venv.sh"

echo "== floors: build the wheel, fresh venv, install it with the floors pinned"
wheel="$(build_wheel "$repo" "$work")"
venv_python="$(fresh_venv "$work/venv")"
"$venv_python" -m pip install --quiet -c "$repo/scripts/floors.txt" "${wheel}[zoo]"

echo "== floors: every pin installed as pinned"
"$venv_python" - "$repo/scripts/floors.txt" <<'PY'
import re
import sys
from importlib.metadata import version

pins = [line.split("==") for line in open(sys.argv[1]) if re.match(r"^[A-Za-z]", line)]
wrong = {name: (pin.strip(), version(name)) for name, pin in pins if version(name) != pin.strip()}
assert not wrong, f"installed versions differ from the floors (pin, installed): {wrong}"
print(f"ok: {len(pins)} floors installed as pinned")
PY

echo "== floors: the smoke subset from outside the checkout"
cd "$work"
"$venv_python" "$repo/scripts/smoke.py"
