#!/usr/bin/env bash
# Runs every test of finstab: formatting and lints, the crates' documentation with warnings as
# errors, the Rust tests of the workspace, short smokes of the safety soak and the benchmark, a
# rebuild of the Python extension from this checkout, the pytest suite, and the manual's build
# with warnings as errors.
#
#   scripts/test.sh           everything (what CI runs; ≈ 30 min on 2 cores from a fresh machine)
#   scripts/test.sh --quick   the tier for iterating (a few minutes once the full set-up has run
#                             once): fmt, clippy, the Rust unit tests, a rebuild of the
#                             extension, and the pytest tests not marked slow, stopping at the
#                             first failure
#
# Each stage prints one line to stderr naming it and the time since the start.
set -euo pipefail
cd "$(dirname "$0")/.."

quick=0
case "${1:-}" in
    "") ;;
    --quick) quick=1 ;;
    *) echo "usage: scripts/test.sh [--quick]" >&2; exit 2 ;;
esac

start=$SECONDS
stage() {
    local t=$((SECONDS - start))
    printf '== test.sh [%dm%02ds] %s\n' $((t / 60)) $((t % 60)) "$1" >&2
}

if [[ $quick == 1 ]]; then
    stage "1/4 cargo fmt --check, clippy"
    cargo fmt --all -- --check
    cargo clippy --workspace --all-targets --quiet -- -D warnings
    stage "2/4 Rust unit tests (cargo test --workspace --lib)"
    cargo test --workspace --lib --quiet
    stage "3/4 rebuild of the Python extension (pip install -e . --no-deps)"
    python -m pip install --quiet --disable-pip-version-check --no-deps -e .
    stage "4/4 pytest -m 'not slow' -x"
    python -m pytest -q -x -m "not slow"
    stage "quick tier passed"
    exit 0
fi

# The test extras (torch and ray among them: ~7 GB installed, minutes of download on a fresh
# machine) install in the background while cargo builds; stage 6 waits for them, then builds
# the extension. (Python 3.10 has no tomllib: there stage 6 installs them.)
mapfile -t extras < <(python - <<'EOF'
try:
    import tomllib
except ImportError:
    raise SystemExit(0)
with open("pyproject.toml", "rb") as f:
    project = tomllib.load(f)["project"]
print("\n".join(project["dependencies"] + project["optional-dependencies"]["dev"]))
EOF
)
extras_log=$(mktemp)
extras_pid=""
if ((${#extras[@]})); then
    python -m pip install --quiet --disable-pip-version-check "${extras[@]}" > "$extras_log" 2>&1 &
    extras_pid=$!
    trap 'kill "$extras_pid" 2> /dev/null || true' EXIT
fi

stage "1/9 cargo fmt --check, clippy (with and without the renderer)"
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --quiet -- -D warnings
cargo clippy -p finstab-core --no-default-features --all-targets --quiet -- -D warnings  # the core without the renderer
stage "2/9 cargo doc (warnings are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --quiet
stage "3/9 Rust tests of the workspace (cargo test --workspace; the examples are clippy's)"
cargo test --workspace --quiet --lib --bins --tests
cargo test --workspace --quiet --doc
# Short smokes of the safety soak (full run: --example soak, 1e7 steps) and of the criterion
# benchmark of the core (full run: cargo bench -p finstab-core).
stage "4/9 smoke of the safety soak"
cargo run --release --quiet -p finstab-core --example soak -- 200000 64
stage "5/9 smoke of the criterion benchmark"
cargo bench --quiet -p finstab-core --bench step -- --test > /dev/null
stage "6/9 pip install -e .[dev] (the extension's release build and the test extras)"
if [[ -n $extras_pid ]] && ! wait "$extras_pid"; then
    cat "$extras_log" >&2
    echo "test.sh: installing the test extras in the background failed (above)" >&2
    exit 1
fi
python -m pip install --quiet --disable-pip-version-check -e ".[dev]"
stage "7/9 pytest (the whole suite)"
python -m pytest -q
# The manual (docs/, Sphinx + MyST, API reference from the docstrings): a warning — a broken
# link or cross-reference, a public name without a docstring — fails the build.
stage "8/9 the manual (sphinx -W)"
python -m sphinx -W --keep-going -q -b html docs build/docs
stage "9/9 all tests passed"
