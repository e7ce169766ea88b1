#!/usr/bin/env bash
# One-time, idempotent set-up of everything gaussloc needs on a fresh Debian machine:
# system tools, the Python environment (training, the ONNX Runtime library the node loads,
# and the independent checkers used by the tests), and a release build of the binary.
# Safe to re-run: each step skips what is already in place.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

# System tools: `ip` and `unshare` run the DDS tests in a private network namespace.
need=()
command -v ip >/dev/null 2>&1 || need+=(iproute2)
command -v unshare >/dev/null 2>&1 || need+=(util-linux)
if [ ${#need[@]} -gt 0 ]; then
    echo "installing system packages: ${need[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq "${need[@]}"
fi
command -v cargo >/dev/null 2>&1 || { echo "error: cargo (Rust toolchain) not found" >&2; exit 1; }

# Python: training package + onnxruntime (its libonnxruntime.so is what `ort` loads).
scripts/setup_python.sh

# Python packages for the tests' independent cross-checks (mcap, mcap-ros2-support, rosbags).
TEST_REQ="$ROOT/scripts/requirements-test.txt"
TEST_STAMP="$ROOT/.venv/.gaussloc-test-requirements.sha256"
TEST_HASH="$(sha256sum "$TEST_REQ" | cut -d' ' -f1)"
if [ ! -f "$TEST_STAMP" ] || [ "$(cat "$TEST_STAMP")" != "$TEST_HASH" ]; then
    "$ROOT/.venv/bin/python" -m pip install --disable-pip-version-check -q -r "$TEST_REQ"
    echo "$TEST_HASH" > "$TEST_STAMP"
fi

# The binary.
cargo build --release --locked --bin gaussloc
echo "set-up complete: $ROOT/target/release/gaussloc"
