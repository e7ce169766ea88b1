#!/usr/bin/env bash
# The simulated data set every training job and the accuracy report use: rendered once, labelled
# once; each step is skipped when its output exists, so it is safe to re-run.
#   training/jobs/data.sh            (from the repository root, after scripts/setup.sh; DATA=... to move it)
#   DATA=data/sim6k-2027 SEED=2027 training/jobs/data.sh   (a second set, for train.py --extra-train)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
DATA="${DATA:-data/sim6k}"
SEED="${SEED:-2026}"
BIN=target/release/gaussloc
[ -x "$BIN" ] || cargo build --release --locked --bin gaussloc

# test.json is the last file a render writes. A render stopped part-way is resumed, keeping its
# images; one of other options (another SEED, another gaussloc version) is refused by --resume,
# and the folder is then rendered anew. Either way the labels of an earlier render are dropped.
if [ ! -f "$DATA/test.json" ]; then
    rm -rf "$DATA/labels"
    RENDER=("$BIN" simulate dataset --out "$DATA" --count 6000 --seed "$SEED" --scale 0.25)
    mkdir -p "$DATA"
    if ! "${RENDER[@]}" --resume 2> "$DATA/render.err"; then
        cat "$DATA/render.err" >&2
        grep -q "rendered with other options" "$DATA/render.err" || exit 1
        echo "data.sh: rendering $DATA anew" >&2
        "${RENDER[@]}"
    fi
    rm -f "$DATA/render.err"
fi
mkdir -p "$DATA/labels"
for split in train validation test; do
    [ -f "$DATA/labels/$split.json" ] || "$BIN" labels --camera "$DATA/camera.json" \
        --poses "$DATA/$split.json" --dims 0.80,0.75,0.32 --out "$DATA/labels/$split.json"
done
