#!/usr/bin/env bash
# The whole test suite, as CI runs it: formatting, lints, the benchmarks run once as smoke tests,
# the doc tests, and every unit and integration test.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo fmt --check
cargo clippy --all-targets --quiet -- -D warnings
cargo test --quiet --benches
cargo test --quiet --doc
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps --quiet
cargo test --quiet --lib --bins --tests
