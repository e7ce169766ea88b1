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
exec unshare -n sh -c 'ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo; exec env GAUSSLOC_DDS_TESTS=1 cargo test --offline --test dds_node -- --include-ignored --test-threads=1'
