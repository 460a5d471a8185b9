#!/usr/bin/env bash
# Runs every test of finstab: formatting and lints, the Rust tests of the workspace, a
# rebuild of the Python extension from this checkout, and the pytest suite.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --quiet -- -D warnings
cargo test --workspace --quiet
python -m pip install --quiet --disable-pip-version-check -e ".[dev]"
python -m pytest -q
