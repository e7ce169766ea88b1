#!/usr/bin/env bash
# Runs every test suite: Rust unit, integration and doc tests; the DDS tests inside a private
# network namespace; and the Python suites (training pipeline, independent MCAP/CDR checks).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
scripts/setup.sh

echo "== Rust tests"
cargo test --locked

if [ -x scripts/test-dds.sh ]; then
    echo "== DDS tests (private network namespace)"
    scripts/test-dds.sh
fi

echo "== Python tests"
.venv/bin/python -m pytest -q training/tests tests/python
