# Shell functions shared by check_bare_wheel.sh and check_floors.sh (source it): the checkout's wheel and a fresh
# virtual environment with CPU PyTorch.

#: The CPU PyTorch both checks install first (as scripts/install.sh: a bare `pip install torch` pulls CUDA).
TORCH_CPU="torch==2.13.0"

# build_wheel REPO WORK: copies the checkout's files (no stale build/ folder) to WORK/src, builds the wheel into
# WORK/dist and prints its path.
build_wheel() {
    local repo="$1" work="$2" python="${PYTHON:-python}"
    local src="$work/src"
    rm -rf "$src" "$work/dist" && mkdir -p "$src"
    (cd "$repo" && git ls-files -z --cached --others --exclude-standard) | while IFS= read -r -d '' file; do
        if [ -e "$repo/$file" ] || [ -L "$repo/$file" ]; then (cd "$repo" && cp -P --parents "$file" "$src"); fi
    done
    "$python" -m pip wheel --quiet --no-deps "$src" -w "$work/dist" >&2
    ls "$work"/dist/sb3_symvd-*.whl
}

# fresh_venv DIR: a new virtual environment (no system site packages) with CPU PyTorch; prints its python.
fresh_venv() {
    local dir="$1" python="${PYTHON:-python}"
    rm -rf "$dir"
    "$python" -m venv "$dir"
    "$dir/bin/python" -m pip install --quiet "$TORCH_CPU" >&2
    echo "$dir/bin/python"
}
