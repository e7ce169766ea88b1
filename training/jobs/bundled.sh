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
# Second stage: a fresh one-cycle schedule on top of the first stage's weights (--init), so a
# session-limited CPU budget can extend training without restarting it.  0 = no second stage.
FT_RUN="${FT_RUN:-runs/bundled-ft}"
FT_EPOCHS="${FT_EPOCHS:-7}"
# Third stage (session 3): another, gentler one-cycle (peak 5e-4) on the second stage's best weights.
FT2_RUN="${FT2_RUN:-runs/bundled-ft2}"
FT2_EPOCHS="${FT2_EPOCHS:-3}"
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
BEST="$RUN/best.pt"
if [ "$FT_EPOCHS" -gt 0 ]; then
    .venv/bin/python -m gaussloc_train.train --data "$DATA" --out "$FT_RUN" --init "$RUN/best.pt" \
        --encoder efficientnet-b0 --decoder-channels 128,64,32,16,16 --net-size 256x160 --resize letterbox \
        --epochs "$FT_EPOCHS" --batch-size 8 --lr 1e-3 --loss w+js --lambda-js 1 --seed 1 --threads "${THREADS:-1}" --resume
    BEST="$FT_RUN/best.pt"
    if [ "$FT2_EPOCHS" -gt 0 ]; then
        .venv/bin/python -m gaussloc_train.train --data "$DATA" --out "$FT2_RUN" --init "$FT_RUN/best.pt" \
            --encoder efficientnet-b0 --decoder-channels 128,64,32,16,16 --net-size 256x160 --resize letterbox \
            --epochs "$FT2_EPOCHS" --batch-size 8 --lr 5e-4 --loss w+js --lambda-js 1 --seed 2 --threads "${THREADS:-1}" --resume
        BEST="$FT2_RUN/best.pt"
    fi
fi
.venv/bin/python -m gaussloc_train.export --checkpoint "$BEST" --out models/gaussloc.onnx
