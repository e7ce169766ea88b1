#!/usr/bin/env bash
# Runs every test suite: Rust unit, integration and doc tests; the DDS tests inside a private
# network namespace; and the Python suites (training pipeline, independent MCAP/CDR checks).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
scripts/setup.sh

echo "== Rust tests"
cargo test --locked

# The SIMD-multiversioned loops (pre-processing's vertical and horizontal filters, the JS confidence) must round
# exactly like their scalar expressions; only an optimised build vectorises them, so check there.
echo "== Bit-exactness of the vectorised loops (release build)"
cargo test --locked --release --lib -- bitwise_the_scalar_expression

# The cargo features the default build leaves out: ROS 2 Humble and the CUDA / TensorRT execution
# providers (not runnable here: no GPU; compiling them catches their code rotting).
echo "== Feature builds compile (humble, cuda, tensorrt)"
cargo check --locked --no-default-features --features humble,cuda,tensorrt --all-targets

# The API documentation builds without a broken or private intra-doc link.
echo "== API documentation (rustdoc, warnings are errors)"
RUSTDOCFLAGS="-D warnings" cargo doc --locked --no-deps

if [ -x scripts/test-dds.sh ]; then
    echo "== DDS tests (private network namespace)"
    scripts/test-dds.sh
fi

echo "== Tiny end-to-end: train a few steps, export, load and run it from Rust"
rm -rf target/tiny-e2e
.venv/bin/python -m gaussloc_train.tiny --out target/tiny-e2e
GAUSSLOC_TINY_MODEL=target/tiny-e2e/tiny.onnx cargo test --locked --test inference real_model

echo "== Python tests"
.venv/bin/python -m pytest -q training/tests tests/python
