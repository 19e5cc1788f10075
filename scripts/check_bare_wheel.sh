#!/usr/bin/env bash
# What `pip install sb3-symvd` (no extras) gives a user: builds the wheel from the checkout, installs it into a
# fresh virtual environment (CPU PyTorch first) and, from outside the checkout, imports SymVDSAC, trains it for a
# few steps on a package env, and runs `python -m sb3_symvd.zoo train --help`. Without the zoo extra (rl-zoo3)
# that prints the plugin's own flags and the `pip install 'sb3-symvd[zoo]'` line, and exits 0; a zoo run exits
# non-zero (2: input refused before anything is built) with the same line. Takes about a minute on a warm pip cache (see the README).
#   bash scripts/check_bare_wheel.sh [WORK_DIR]    (default: a temporary folder, removed afterwards)
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="${1:-$(mktemp -d)}"
[ $# -ge 1 ] || trap 'rm -rf "$work"' EXIT
mkdir -p "$work"

source "$repo/scripts/wheel_venv.sh"
echo "== bare wheel: copy the checkout's files (no stale build/ folder), build the wheel"
wheel="$(build_wheel "$repo" "$work")"

echo "== bare wheel: fresh venv, CPU torch, then the wheel without extras"
venv_python="$(fresh_venv "$work/venv")"
"$venv_python" -m pip install --quiet "$wheel"

echo "== bare wheel: use it from outside the checkout"
cd "$work"
"$venv_python" - <<'EOF'
import importlib.util
import sys

import sb3_symvd
from sb3_symvd import SymVDSAC
from sb3_symvd.envs import make_env
from sb3_symvd.zoo.config_files import default_config

assert "site-packages" in sb3_symvd.__file__, f"imported the checkout, not the wheel: {sb3_symvd.__file__}"
assert "pybullet" not in sys.modules, "import sb3_symvd imported pybullet"
extras_modules = ("rl_zoo3", "json_numpy", "pyarrow", "requests", "tensorboard")
installed = [name for name in extras_modules if importlib.util.find_spec(name)]
assert not installed, f"packages of the extras are installed: {installed}"
config = default_config("symvd_sac", "cpu")
assert config.is_file() and "site-packages" in str(config), config
env = make_env("BlockReaching", obs_size=32, max_episode_steps=10)
small = dict(buffer_size=200, learning_starts=10, batch_size=4, n_demo_episodes=1)
model = SymVDSAC("EquiCnnPolicy", env, policy_kwargs=dict(n_hidden=4, encoder="reference"), **small)
model.learn(20)
print(f"ok: sb3_symvd {sb3_symvd.__version__} from {sb3_symvd.__file__}; zoo YAML {config}; learned 20 steps")
EOF
help="$("$venv_python" -m sb3_symvd.zoo train --help)"
grep -q -- "--preset" <<<"$help" && grep -qF "pip install 'sb3-symvd[zoo]'" <<<"$help" \
    || { echo "zoo --help without rl-zoo3 did not list --preset and the zoo extra:"; echo "$help"; exit 1; }
if run="$("$venv_python" -m sb3_symvd.zoo train --algo symvd_sac --env symvd/BlockReaching-v0 2>&1)"; then
    echo "a zoo run without rl-zoo3 exited 0: $run"; exit 1
fi
grep -qF "pip install 'sb3-symvd[zoo]'" <<<"$run" || { echo "a zoo run without rl-zoo3 said: $run"; exit 1; }
echo "ok: python -m sb3_symvd.zoo train --help lists the plugin flags and names the zoo extra; a run fails with it"
