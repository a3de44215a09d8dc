#!/usr/bin/env bash
# The whole test suite, as CI runs it: formatting, lints, the user guide's build, the benchmarks
# run once as smoke tests, the doc tests, every unit and integration test (tests/guide.rs checks
# the built guide's links and runs its runnable commands), and a bounded run of the wire-format
# fuzzer.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# The Rerun SDK for Python that reads the .rrd files back (tests/telemetry.rs).
bash scripts/setup_rerun_sdk.sh
bash scripts/setup_pybullet_data.sh
# Cyclone DDS for Python: the independent ROS 2 peer of tests/ros2.rs.
bash scripts/setup_cyclonedds.sh
# MuJoCo with Cyclone DDS for Python: the remote of another physics engine in tests/mujoco.rs.
bash scripts/setup_mujoco.sh
cargo fmt --check
cargo clippy --all-targets --quiet -- -D warnings
# The user guide (mdBook), built into target/book; a warning (an unclosed tag, say) fails it.
bash scripts/setup_mdbook.sh
guide_log=$(mdbook build docs 2>&1) || { echo "$guide_log" >&2; exit 1; }
if echo "$guide_log" | grep -q "WARN\|ERROR"; then
    echo "$guide_log" >&2
    echo "test.sh: the guide builds with warnings" >&2
    exit 1
fi
cargo test --quiet --benches
cargo test --quiet --doc
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps --quiet
# Every test binary runs even after one fails (one failure does not hide the others); the
# fuzzer below runs too, and the script still exits non-zero.
status=0
cargo test --quiet --no-fail-fast --lib --bins --tests || status=$?
# The datagram parser under libFuzzer (cargo fuzz), a bounded number of inputs. cargo fuzz passes
# the compiler its sanitizer-coverage flags, which a stable toolchain takes with RUSTC_BOOTSTRAP.
if ! cargo fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz --locked --version 0.13.2 --quiet
fi
(cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run --sanitizer none datagram -- -runs=300000 -max_len=1400 2>&1 | tail -n 3)
if [ "$status" -ne 0 ]; then
    echo "test.sh: the tests failed (cargo test exited $status)" >&2
fi
exit "$status"
