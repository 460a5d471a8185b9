#!/usr/bin/env bash
# Runs every test of finstab: formatting and lints, the Rust tests of the workspace, a short
# safety soak, a rebuild of the Python extension from this checkout, and the pytest suite.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --quiet -- -D warnings
cargo clippy -p finstab-core --no-default-features --all-targets --quiet -- -D warnings  # the core without the renderer
cargo test --workspace --quiet
# Short smokes of the safety soak (full run: --example soak, 1e7 steps) and of the criterion
# benchmark of the core (full run: cargo bench -p finstab-core).
cargo run --release --quiet -p finstab-core --example soak -- 200000 64
cargo bench --quiet -p finstab-core --bench step -- --test > /dev/null
python -m pip install --quiet --disable-pip-version-check -e ".[dev]"
python -m pytest -q
