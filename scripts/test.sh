#!/usr/bin/env bash
# Runs every test suite: Rust unit, integration and doc tests; the DDS tests inside a private
# network namespace; and the Python suites (training pipeline, independent MCAP/CDR checks).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
scripts/setup.sh
# The DDS tests run only inside the namespace scripts/test-dds.sh makes (which sets this
# itself): one exported in the caller's shell would let the Python suite, on this machine's
# network, start the Cyclone DDS interop test.
unset GAUSSLOC_DDS_TESTS
# The whole suite: a test that would skip for want of ONNX Runtime (or the DDS interop test
# for want of cyclonedds) fails instead, so that a broken set-up cannot pass as green.
export GAUSSLOC_NO_SKIP=1

# In a private network namespace too (loopback only), built first (no registry in there): the
# tests open no DDS participant outside scripts/test-dds.sh, and if one ever did, its packets
# could not leave the machine.
echo "== Rust tests"
cargo test --locked --no-run
unshare -n sh -ec 'ip link set lo up; exec cargo test --locked --offline'

# The SIMD-multiversioned loops (pre-processing's vertical and horizontal filters, the JS confidence) must round
# exactly like their scalar expressions; only an optimised build vectorises them, so check there.
echo "== Bit-exactness of the vectorised loops (release build)"
# (Three tests: a renamed one would leave the filter matching fewer, and "0 passed" is green.)
BITWISE_LOG="${CARGO_TARGET_DIR:-target}/bitwise.log"
cargo test --locked --release --lib -- bitwise_the_scalar_expression 2>&1 | tee "$BITWISE_LOG"
grep -q "test result: ok. 3 passed" "$BITWISE_LOG" \
    || { echo "error: expected 3 bit-exactness tests ($BITWISE_LOG)" >&2; exit 1; }

# The cargo features the default build leaves out: ROS 2 Humble and the CUDA / TensorRT execution
# providers (not runnable here: no GPU; compiling them catches their code rotting).
echo "== Feature builds compile (humble, cuda, tensorrt)"
cargo check --locked --no-default-features --features humble,cuda,tensorrt --all-targets

# The API documentation builds without a broken or private intra-doc link.
echo "== API documentation (rustdoc, warnings are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --locked --no-deps

echo "== DDS tests (private network namespace)"
sh scripts/test-dds.sh

echo "== Tiny end-to-end: train a few steps, export, load and run it from Rust"
rm -rf target/tiny-e2e
.venv/bin/python -m gaussloc_train.tiny --out target/tiny-e2e
GAUSSLOC_TINY_MODEL=target/tiny-e2e/tiny.onnx cargo test --locked --test inference real_model

echo "== Python tests"
.venv/bin/python -m pytest -q training/tests tests/python
