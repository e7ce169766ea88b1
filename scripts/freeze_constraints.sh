#!/usr/bin/env bash
# Regenerates training/constraints.txt from the project's .venv: every installed package pinned,
# the transitive ones too. Run after changing training/requirements.txt or
# scripts/requirements-test.txt and installing them without the constraints:
#   .venv/bin/pip install -r training/requirements.txt -r scripts/requirements-test.txt
#   scripts/freeze_constraints.sh
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="$ROOT/training/constraints.txt"
trap 'rm -f "$OUT.tmp"' EXIT
{
    echo "# Every Python package of the project's .venv, pinned (scripts/freeze_constraints.sh writes"
    echo "# this file): scripts/setup_python.sh and scripts/setup.sh install training/requirements.txt"
    echo "# and scripts/requirements-test.txt under these constraints (pip -c), so a fresh set-up gets"
    echo "# the versions the tests last passed with, the transitive dependencies too."
    "$ROOT/.venv/bin/python" -m pip freeze --disable-pip-version-check --exclude pip --exclude setuptools
} > "$OUT.tmp"
mv "$OUT.tmp" "$OUT"
echo "wrote $OUT ($(grep -c '==' "$OUT") packages)"
