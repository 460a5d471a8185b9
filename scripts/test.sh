#!/usr/bin/env bash
# Runs every test of finstab: formatting and lints, the crates' documentation with warnings as
# errors, the Rust tests of the workspace, short smokes of the safety soak and the benchmark,
# the Python extension built once as a wheel, the pytest suite in the two venvs users have, and
# the manual's build with warnings as errors.
#
#   scripts/test.sh           everything (what CI runs; ≈ 30 min on 2 cores from a fresh machine)
#   scripts/test.sh --quick   the tier for iterating (a few minutes once the full run has made
#                             the venvs): fmt, clippy, the Rust unit tests, the wheel rebuilt
#                             into the users' venv, and the pytest tests not marked slow or
#                             rllib there, stopping at the first failure
#   scripts/test.sh --lowest  the quick tier's pytest (and the RLlib tests not marked slow) in
#                             venvs of the lowest versions finstab's bounds allow (uv's
#                             --resolution lowest-direct): the bounds are true (≈ 10 min)
#
# The test venvs live outside the checkout, in $FINSTAB_TEST_VENVS (default
# ${TMPDIR:-/tmp}/finstab-test-venvs), made with uv (installed with pip if missing):
#   users   the newest versions pyproject's bounds allow, without Ray: what a user who installs
#           finstab without Ray gets (`pip install ".[dev]"`: every extra but rllib, and the
#           test tools). Every test not marked `rllib` runs here.
#   rllib   Ray RLlib and the Gymnasium it pins (`pip install ".[dev-rllib]"`): the tests
#           marked `rllib`.
# A full run makes both anew from a fresh resolution, printed at the start of its log, so that
# a new release of a dependency that breaks finstab fails here, not for a user. The quick tier
# reuses the users' venv (and makes it if it is missing).
#
# Each stage prints one line to stderr naming it and the time since the start.
set -euo pipefail
cd "$(dirname "$0")/.."

mode=full
case "${1:-}" in
    "") ;;
    --quick) mode=quick ;;
    --lowest) mode=lowest ;;
    *) echo "usage: scripts/test.sh [--quick | --lowest]" >&2; exit 2 ;;
esac

start=$SECONDS
stage() {
    local t=$((SECONDS - start))
    printf '== test.sh [%dm%02ds] %s\n' $((t / 60)) $((t % 60)) "$1" >&2
}

PY=$(command -v python3 || command -v python)
if ! "$PY" -m uv --version > /dev/null 2>&1; then
    "$PY" -m pip install --quiet --disable-pip-version-check "uv>=0.5"
fi
uv() { "$PY" -m uv "$@"; }
VENVS=${FINSTAB_TEST_VENVS:-${TMPDIR:-/tmp}/finstab-test-venvs}
mkdir -p "$VENVS"

# resolve VENV EXTRA [ARGS]: the versions VENV gets (finstab's requirements with EXTRA, the
# newest the bounds allow unless ARGS say otherwise), pinned in $VENVS/VENV.lock and printed.
resolve() {
    local venv=$1 extra=$2
    shift 2
    "$PY" scripts/requirements.py "$extra" \
        | uv pip compile --quiet --no-header --no-annotate --python "$PY" "$@" - -o "$VENVS/$venv.lock"
    echo "== venv $venv ($VENVS/$venv, finstab[$extra]): the versions it installs" >&2
    paste -sd ' ' "$VENVS/$venv.lock" >&2
}
# provision VENV: VENV made anew with exactly its lock.
provision() {
    uv venv --quiet --clear --python "$PY" "$VENVS/$1"
    uv pip sync --quiet --python "$VENVS/$1/bin/python" "$VENVS/$1.lock"
}
# wheel: builds the extension (release) once, as a wheel, and prints its path.
wheel() {
    rm -rf "$VENVS/wheel"
    uv build --quiet --wheel --out-dir "$VENVS/wheel" . >&2
    ls "$VENVS"/wheel/finstab-*.whl
}
# install_wheel VENV WHEEL: finstab from WHEEL into VENV (its dependencies are the lock's), checked.
install_wheel() {
    uv pip install --quiet --python "$VENVS/$1/bin/python" --no-deps --reinstall "$2"
    uv pip check --quiet --python "$VENVS/$1/bin/python"
}
# inside VENV CMD...: runs CMD with VENV activated.
inside() {
    local venv=$1
    shift
    PATH="$VENVS/$venv/bin:$PATH" VIRTUAL_ENV="$VENVS/$venv" "$@"
}

if [[ $mode == lowest ]]; then
    # The lowest versions the bounds allow (uv's lowest-direct: each of finstab's own
    # requirements at its bound, or at the lowest version that installs beside the others).
    stage "1/4 the venvs of the lowest versions the bounds allow"
    resolve lowest dev --resolution lowest-direct
    resolve lowest-rllib dev-rllib --resolution lowest-direct
    provision lowest
    provision lowest-rllib
    stage "2/4 the extension's wheel into both"
    whl=$(wheel)
    install_wheel lowest "$whl"
    install_wheel lowest-rllib "$whl"
    # The client matrix's "last run" names CI's venvs, not these.
    stage "3/4 pytest -m 'not slow and not rllib' -x (the lowest venv)"
    inside lowest python -m pytest -q -x -m "not slow and not rllib" \
        --deselect tests/test_docs.py::test_the_client_matrix_last_run_is_this_venvs
    stage "4/4 pytest -m 'rllib and not slow' -x (the lowest RLlib venv)"
    mapfile -t rllib_files < <(grep -l "mark\.rllib" tests/test_*.py)
    inside lowest-rllib python -m pytest -q -x -m "rllib and not slow" "${rllib_files[@]}" \
        --deselect tests/test_docs.py::test_the_client_matrix_ray_rows_name_the_rllib_venvs_versions
    stage "the lowest bounds passed"
    exit 0
fi

if [[ $mode == quick ]]; then
    stage "1/4 cargo fmt --check, clippy"
    cargo fmt --all -- --check
    cargo clippy --workspace --all-targets --quiet -- -D warnings
    if [[ ! -x $VENVS/users/bin/python ]]; then
        resolve users dev
        provision users
    fi
    stage "2/4 Rust unit tests (cargo test --workspace --lib)"
    cargo test --workspace --lib --quiet
    stage "3/4 the extension's wheel into the users' venv"
    install_wheel users "$(wheel)"
    stage "4/4 pytest -m 'not slow and not rllib' -x (the users' venv)"
    inside users python -m pytest -q -x -m "not slow and not rllib"
    stage "quick tier passed"
    exit 0
fi

stage "0/10 the test venvs: resolved now, installed while cargo builds"
resolve users dev
resolve rllib dev-rllib
venvs_log=$VENVS/provision.log
(provision users && provision rllib) > "$venvs_log" 2>&1 &
venvs_pid=$!
trap 'kill "$venvs_pid" 2> /dev/null || true' EXIT

stage "1/10 cargo fmt --check, clippy (with and without the renderer)"
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --quiet -- -D warnings
cargo clippy -p finstab-core --no-default-features --all-targets --quiet -- -D warnings  # the core without the renderer
stage "2/10 cargo doc (warnings are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --quiet
stage "3/10 Rust tests of the workspace (cargo test --workspace; the examples are clippy's)"
cargo test --workspace --quiet --lib --bins --tests
cargo test --workspace --quiet --doc
# Short smokes of the safety soak (full run: --example soak, 1e7 steps) and of the criterion
# benchmark of the core (full run: cargo bench -p finstab-core).
stage "4/10 smoke of the safety soak"
cargo run --release --quiet -p finstab-core --example soak -- 200000 64
stage "5/10 smoke of the criterion benchmark"
cargo bench --quiet -p finstab-core --bench step -- --test > /dev/null
stage "6/10 the extension's wheel (release build), installed into both venvs"
whl=$(wheel)
if ! wait "$venvs_pid"; then
    cat "$venvs_log" >&2
    echo "test.sh: making the test venvs failed (above)" >&2
    exit 1
fi
install_wheel users "$whl"
install_wheel rllib "$whl"
stage "7/10 pytest -m 'not rllib' (the users' venv: the whole suite but RLlib's)"
inside users python -m pytest -q -m "not rllib"
stage "8/10 pytest -m rllib (the RLlib venv)"
# Only the files with tests marked rllib: the others import what this venv lacks.
mapfile -t rllib_files < <(grep -l "mark\.rllib" tests/test_*.py)
inside rllib python -m pytest -q -m rllib "${rllib_files[@]}"
# The manual (docs/, Sphinx + MyST, API reference from the docstrings): a warning — a broken
# link or cross-reference, a public name without a docstring — fails the build.
stage "9/10 the manual (sphinx -W)"
inside users python -m sphinx -W --keep-going -q -b html docs build/docs
stage "10/10 all tests passed"
