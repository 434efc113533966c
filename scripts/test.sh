#!/usr/bin/env bash
# The whole test suite: formatting, lints with warnings denied, and every test in the
# workspace (the OpenCV crates vision and camera-hil included). CI runs exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh

cargo fmt --all -- --check
cargo clippy --workspace --all-targets --locked -- -D warnings
# nextest does not run doctests, so they run here first; nextest, which runs every other
# test, comes last so its summary is the suite's closing line.
cargo test --workspace --locked --doc
cargo nextest run --workspace --locked --no-fail-fast
