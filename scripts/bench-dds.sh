#!/bin/sh
# Runs the DDS image→ellipse latency benchmark (benches/dds_latency.rs) inside a private network
# namespace, so that no DDS traffic leaves this process tree: loopback only, with multicast for
# SPDP discovery. GAUSSLOC_BENCH_MODEL and GAUSSLOC_BENCH_FRAMES pass through.
set -eu
cd "$(dirname "$0")/.."
# Build first: there is no registry inside the namespace.
cargo bench --offline --bench dds_latency --no-run
exec unshare -n sh -ec 'ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo; exec env GAUSSLOC_DDS_TESTS=1 RUST_LOG="${RUST_LOG:-warn,rustdds=error}" cargo bench --offline --bench dds_latency'
