#!/usr/bin/env bash
# Runs every test of finstab: formatting and lints, the crates' documentation with warnings as
# errors, the Rust tests of the workspace, short smokes of the safety soak and the benchmark, a
# rebuild of the Python extension from this checkout, the pytest suite, and the manual's build
# with warnings as errors.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --quiet -- -D warnings
cargo clippy -p finstab-core --no-default-features --all-targets --quiet -- -D warnings  # the core without the renderer
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --quiet
cargo test --workspace --quiet
# Short smokes of the safety soak (full run: --example soak, 1e7 steps) and of the criterion
# benchmark of the core (full run: cargo bench -p finstab-core).
cargo run --release --quiet -p finstab-core --example soak -- 200000 64
cargo bench --quiet -p finstab-core --bench step -- --test > /dev/null
python -m pip install --quiet --disable-pip-version-check -e ".[dev]"
python -m pytest -q
# The manual (docs/, Sphinx + MyST, API reference from the docstrings): a warning — a broken
# link or cross-reference, a public name without a docstring — fails the build.
python -m sphinx -W --keep-going -q -b html docs build/docs
