#!/usr/bin/env bash
# The whole test suite: set-up, formatting, lints, the stage binaries the process tests run,
# then every crate's unit and integration tests.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
. scripts/setup.sh
cargo fmt --all --check
cargo clippy --workspace --all-targets --quiet -- -D warnings
# Bins and tests in one build: the same features as `cargo test` (dev-dependencies included),
# so the test run below reuses every artifact instead of building the dependencies again.
cargo build --workspace --bins --tests --quiet
cargo test --workspace "$@"
