#!/usr/bin/env bash
# One-time, idempotent set-up of everything gaussloc needs on a fresh Debian machine:
# system tools, the Python environment (training, the ONNX Runtime library the node loads,
# and the independent checkers used by the tests), and a release build of the binary.
# Safe to re-run: each step skips what is already in place.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

# Disk space, checked before anything is installed: a fresh set-up writes about 6 GiB of Python
# environment (PyTorch and its CUDA libraries come as one PyPI wheel set) and the test command about
# 5 GiB of build outputs; running out half-way leaves a broken .venv and pip's bare "No space left
# on device". Only what is still missing is counted: the environment once its requirements stamp is
# written (a venv that pip died in has none), the builds once their binary exists.
# GAUSSLOC_SKIP_DISK_CHECK=1 skips the check.
if [ "${GAUSSLOC_SKIP_DISK_CHECK:-0}" != 1 ]; then
    target_dir="${CARGO_TARGET_DIR:-$ROOT/target}"
    need_gib=0
    [ -f "$ROOT/.venv/.gaussloc-requirements.sha256" ] || need_gib=$((need_gib + 6))
    [ -x "$target_dir/debug/gaussloc" ] || need_gib=$((need_gib + 3))
    [ -x "$target_dir/release/gaussloc" ] || need_gib=$((need_gib + 2))
    free_kib="$(df -k --output=avail "$ROOT" 2>/dev/null | tail -n 1 | tr -d ' ' || true)"
    case "$free_kib" in
        '' | *[!0-9]*) echo "note: cannot read the free disk space of $ROOT; not checked" >&2 ;;
        *)
            if [ "$free_kib" -lt $((need_gib * 1024 * 1024)) ]; then
                echo "error: $((free_kib / 1024 / 1024)) GiB free on the file system of $ROOT;" \
                    "the set-up still to do needs about $need_gib GiB (.venv ~6, target/ ~5)." \
                    "Free some space (or set GAUSSLOC_SKIP_DISK_CHECK=1) and re-run." >&2
                exit 1
            fi
            ;;
    esac
fi

# System tools: `ip` and `unshare` run the DDS tests in a private network namespace; Python
# (3.11 or newer, with venv) holds the training package and the ONNX Runtime library; a C
# compiler builds the zstd and lz4 the MCAP crate links, and links every Rust binary.
need=()
command -v ip >/dev/null 2>&1 || need+=(iproute2)
command -v unshare >/dev/null 2>&1 || need+=(util-linux)
if [ -z "${PYTHON:-}" ]; then
    command -v python3 >/dev/null 2>&1 || need+=(python3)
    python3 -c 'import ensurepip, venv' >/dev/null 2>&1 || need+=(python3-venv)
fi
command -v cc >/dev/null 2>&1 || need+=(gcc libc6-dev)
if [ ${#need[@]} -gt 0 ]; then
    echo "installing system packages: ${need[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq "${need[@]}"
fi
# Rust itself is no Debian package of a recent enough version (the crate needs 1.89): a
# prerequisite (README).
command -v cargo >/dev/null 2>&1 || { echo "error: cargo (Rust toolchain, 1.89 or newer) not found" >&2; exit 1; }

# Python: training package + onnxruntime (its libonnxruntime.so is what `ort` loads).
scripts/setup_python.sh

# Python packages for the tests' independent cross-checks (mcap, mcap-ros2-support, rosbags).
TEST_REQ="$ROOT/scripts/requirements-test.txt"
TEST_STAMP="$ROOT/.venv/.gaussloc-test-requirements.sha256"
CONSTRAINTS="$ROOT/training/constraints.txt"
TEST_HASH="$(cat "$TEST_REQ" "$CONSTRAINTS" | sha256sum | cut -d' ' -f1)"
if [ ! -f "$TEST_STAMP" ] || [ "$(cat "$TEST_STAMP")" != "$TEST_HASH" ]; then
    "$ROOT/.venv/bin/python" -m pip install --disable-pip-version-check -q -r "$TEST_REQ" -c "$CONSTRAINTS"
    echo "$TEST_HASH" > "$TEST_STAMP"
fi

# The binary.
cargo build --release --locked --bin gaussloc
echo "set-up complete: $ROOT/target/release/gaussloc"
