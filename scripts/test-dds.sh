#!/bin/sh
# Runs the DDS integration test (tests/dds_node.rs) inside a private network namespace, so that
# no DDS traffic leaves this process tree: loopback only, with multicast for SPDP discovery.
# The tests run one at a time: each starts a node, and two at once on two cores under load
# only make discovery and service timeouts likelier.
# Needs unshare(1) with CAP_SYS_ADMIN (root, or a user namespace), and ip(8).
set -eu
cd "$(dirname "$0")/.."
# Build first: there is no registry inside the namespace.
cargo test --offline --test dds_node --no-run
# Inside: the Rust DDS tests, then the Cyclone DDS interop test (a second DDS implementation,
# the one under rmw_cyclonedds_cpp, talking to the node) when the venv has cyclonedds.
PYTEST=""
if [ -x .venv/bin/python ] && .venv/bin/python -c 'import cyclonedds, pytest' 2>/dev/null; then
    PYTEST="&& GAUSSLOC_BIN=${CARGO_TARGET_DIR:-target}/debug/gaussloc .venv/bin/python -m pytest -q tests/python/test_dds_interop.py"
elif [ -n "${GAUSSLOC_NO_SKIP:-}" ]; then
    echo "test-dds.sh: .venv lacks cyclonedds/pytest (scripts/setup.sh installs them)" >&2
    exit 1
else
    echo "test-dds.sh: .venv lacks cyclonedds/pytest (scripts/setup.sh installs them); interop test not run" >&2
fi
exec unshare -n sh -ec "ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo; export GAUSSLOC_DDS_TESTS=1; cargo test --offline --test dds_node -- --include-ignored --test-threads=1 $PYTEST"
