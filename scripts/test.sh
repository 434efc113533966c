#!/usr/bin/env bash
# The whole test suite: formatting, lints with warnings denied, and every test in the
# workspace (OpenCV vision crate included). CI runs exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh

cargo fmt --all -- --check
cargo clippy --workspace --all-targets --locked -- -D warnings
cargo nextest run --workspace --locked --no-fail-fast
# nextest does not run doctests.
cargo test --workspace --locked --doc
