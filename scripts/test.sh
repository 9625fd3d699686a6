#!/usr/bin/env bash
# The whole test suite: set-up, formatting, lints, the stage binaries the process tests run,
# then every crate's unit and integration tests.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
. scripts/setup.sh
cargo fmt --all --check
# Clippy, warnings denied, lints the workspace's own crates while they are built: clippy-driver
# is their compiler, as `cargo clippy` sets it up (RUSTC_WORKSPACE_WRAPPER, CLIPPY_ARGS), but
# in the real build, so the dependencies are compiled once instead of being checked once more
# (a separate `cargo clippy` took 8.6 of 22.5 minutes on 2 cores).
export RUSTC_WORKSPACE_WRAPPER="$(rustc --print sysroot)/bin/clippy-driver"
export CLIPPY_ARGS="-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__"
# Every target in one build (bins, tests, examples, benches: what `clippy --all-targets` lints)
# with the features `cargo test` uses, so the test run below reuses every artifact.
cargo build --workspace --all-targets --quiet
cargo test --workspace "$@"
