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

# test.json is the last file a render writes. A render stopped part-way is resumed: its images
# are kept (the folder's options file says they are these options'), the labels of any earlier
# render are dropped.
if [ ! -f "$DATA/test.json" ]; then
    rm -rf "$DATA/labels"
    "$BIN" simulate dataset --out "$DATA" --count 6000 --seed "$SEED" --scale 0.25 --resume
fi
mkdir -p "$DATA/labels"
for split in train validation test; do
    [ -f "$DATA/labels/$split.json" ] || "$BIN" labels --camera "$DATA/camera.json" \
        --poses "$DATA/$split.json" --dims 0.80,0.75,0.32 --out "$DATA/labels/$split.json"
done
