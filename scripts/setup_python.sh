#!/usr/bin/env bash
# Set up the Python training environment (idempotent, safe to re-run).
#
# * creates <repo>/.venv with `python3 -m venv` if it does not exist;
# * installs training/requirements.txt into it, under training/constraints.txt (every
#   package pinned, the transitive ones too: scripts/freeze_constraints.sh);
# * makes the `gaussloc_train` package importable through a .pth file that
#   points at <repo>/training (an editable install without a build step).
#
# A stamp file in the venv holds the hash of the requirements, the constraints and the repository
# path; when it matches, nothing is installed again.  Environment overrides:
# PYTHON (interpreter used to create the venv, default python3).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
REQ="$ROOT/training/requirements.txt"
CONSTRAINTS="$ROOT/training/constraints.txt"
STAMP="$VENV/.gaussloc-requirements.sha256"

# A venv whose creation stopped half-way (python written, pip not yet: an interrupted ensurepip)
# or whose base interpreter has gone is made anew, and everything reinstalled into it.
if [ -x "$VENV/bin/python" ] && ! "$VENV/bin/python" -m pip --version >/dev/null 2>&1; then
    echo "$VENV is incomplete (no pip); creating it again"
    rm -f "$STAMP"
    NEW_VENV=1
fi
if [ ! -x "$VENV/bin/python" ] || [ -n "${NEW_VENV:-}" ]; then
    # The pinned wheels (numpy 2.4, cyclonedds' cp311) need Python 3.11 or newer.
    if ! "${PYTHON:-python3}" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
        echo "setup_python.sh: ${PYTHON:-python3} is $("${PYTHON:-python3}" --version 2>&1); Python >= 3.11 is needed (set PYTHON)" >&2
        exit 1
    fi
    # Debian's python3 has no venv module until python3-venv is installed.
    if ! "${PYTHON:-python3}" -c 'import ensurepip, venv' 2>/dev/null; then
        echo "installing python3-venv"
        export DEBIAN_FRONTEND=noninteractive
        apt-get update -qq
        apt-get install -y -qq python3-venv
    fi
    echo "creating $VENV"
    "${PYTHON:-python3}" -m venv --clear "$VENV"
    rm -f "$STAMP"
fi
PY="$VENV/bin/python"

HASH="$( { cat "$REQ" "$CONSTRAINTS"; echo "$ROOT"; } | sha256sum | cut -d' ' -f1)"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$HASH" ]; then
    echo "python environment up to date ($VENV)"
else
    # A download can arrive corrupt (seen once: torch's wheel failing its pinned hash, and
    # fine on the next try); pip retries connection errors but not that, so try again here.
    for attempt in 1 2 3; do
        if "$PY" -m pip install --disable-pip-version-check -q -r "$REQ" -c "$CONSTRAINTS"; then
            break
        elif [ "$attempt" = 3 ]; then
            echo "setup_python.sh: pip install failed three times" >&2
            exit 1
        fi
        echo "setup_python.sh: pip install failed (attempt $attempt of 3); retrying" >&2
        sleep 5
    done
    SITE="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
    echo "$ROOT/training" > "$SITE/gaussloc_train.pth"
    "$PY" -c "import gaussloc_train"
    echo "$HASH" > "$STAMP"
    echo "python environment ready ($VENV)"
fi

# The onnxruntime shared library the Rust ort crate can load (ORT_DYLIB_PATH).
ORT_LIB="$(ls "$VENV"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so* 2>/dev/null | head -n1 || true)"
if [ -z "$ORT_LIB" ]; then
    # Without it every inference test would skip (and the node could not load a model).
    echo "setup_python.sh: the onnxruntime wheel in $VENV has no libonnxruntime.so" >&2
    exit 1
fi
echo "ORT_DYLIB_PATH=$ORT_LIB"
