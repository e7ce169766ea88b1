#!/usr/bin/env bash
# Trains the bundled model from scratch, resumably: render the data set, label it, train, export.
# Every step skips what is already done, so re-running after an interruption continues.
#   training/jobs/bundled.sh            (from the repository root, after scripts/setup.sh)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
DATA="${DATA:-data/sim6k}"
RUN="${RUN:-runs/bundled}"
EPOCHS="${EPOCHS:-3}"
BIN=target/release/gaussloc
[ -x "$BIN" ] || cargo build --release --locked --bin gaussloc

if [ ! -f "$DATA/test.json" ]; then
    "$BIN" simulate dataset --out "$DATA" --count 6000 --seed 2026 --scale 0.25
fi
mkdir -p "$DATA/labels"
for split in train validation test; do
    [ -f "$DATA/labels/$split.json" ] || "$BIN" labels --camera "$DATA/camera.json" \
        --poses "$DATA/$split.json" --dims 0.80,0.75,0.32 --out "$DATA/labels/$split.json"
done

.venv/bin/python -m gaussloc_train.train --data "$DATA" --out "$RUN" \
    --encoder efficientnet-b0 --decoder-channels 128,64,32,16,16 --net-size 256x160 --resize letterbox \
    --epochs "$EPOCHS" --batch-size 8 --lr 2e-3 --loss w+js --lambda-js 1 --seed 0 --threads "${THREADS:-1}" --resume
.venv/bin/python -m gaussloc_train.export --checkpoint "$RUN/best.pt" --out models/gaussloc.onnx
