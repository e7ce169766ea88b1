#!/usr/bin/env bash
# Trains the bundled model from scratch, resumably: render the data set, label it, train, export.
# Every step skips what is already done, so re-running after an interruption continues.
#   training/jobs/bundled.sh            (from the repository root, after scripts/setup.sh)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
source training/jobs/recipe.sh
DATA="${DATA:-data/sim6k}"
RUN="${RUN:-runs/bundled}"
EPOCHS="${EPOCHS:-3}"
# Later stages: each a fresh one-cycle schedule on the previous stage's best weights (--init), so a
# session-limited CPU budget extends training without restarting it.  Each line is
# "run epochs peak-lr seed loss [train.py options]" (e.g. --last-epoch N: leave once N epochs of the
# schedule are done, as session 5 did for time; a rerun trains no more; --no-augment: train on the rendered images as they are;
# --augment photometric: only the photometric part of the augmentation);
# STAGES="" (set and empty) runs the first stage only.  Sessions 2-6 added one each, session 8 two and
# sessions 9, 10, 12 and 13 one each (with L_JS alone: the ablation's best loss, docs/ACCURACY.md; sessions
# 12 and 13 without augmentation, which had held the model back: docs/ACCURACY.md, "Training without
# augmentation"; session 21 one at a larger input, 288x192, with weight averaging: "A larger input").
# A stage's --net-size overrides NET_ARGS' (the network is fully convolutional; --init takes the
# previous stage's weights at any input size), and the last stage's is the bundled model's.
# (Sessions 5 and 8 started a stage from the shipped ONNX file through gaussloc_train.import_onnx, as no
# checkpoint had survived; from scratch this script chains the checkpoints instead: models/README.md.)
STAGES="${STAGES-runs/bundled-ft 7 1e-3 1 w+js
runs/bundled-ft2 3 5e-4 2 w+js
runs/bundled-ft3 5 5e-4 3 w+js
runs/bundled-ft4 6 3e-4 4 w+js --last-epoch 5
runs/bundled-ft5 8 2e-4 5 w+js
runs/bundled-ft6 6 2e-4 6 js
runs/bundled-ft7 4 1e-4 7 js
runs/bundled-ft8 8 1e-4 8 js
runs/bundled-ft9 8 1e-4 9 js
runs/bundled-ft10 8 1e-4 10 js --no-augment
runs/bundled-ft11 8 1e-4 11 js --no-augment
runs/bundled-ft12 2 1e-4 19 js --no-augment --ema-decay 0.999 --net-size 288x192}"
DATA="$DATA" training/jobs/data.sh

.venv/bin/python -m gaussloc_train.train --data "$DATA" --out "$RUN" "${NET_ARGS[@]}" "${STAGE1_ARGS[@]}" \
    --epochs "$EPOCHS" --loss w+js --threads "${THREADS:-1}" --resume
BEST="$RUN/best.pt"
while read -r stage epochs lr seed loss options; do
    [ -n "$stage" ] || continue
    .venv/bin/python -m gaussloc_train.train --data "$DATA" --out "$stage" --init "$BEST" "${NET_ARGS[@]}" "${STAGE_ARGS[@]}" \
        --epochs "$epochs" --lr "$lr" --loss "$loss" --seed "$seed" --threads "${THREADS:-1}" --resume $options < /dev/null  # options: split into words on purpose
    BEST="$stage/best.pt"
done <<< "$STAGES"
.venv/bin/python -m gaussloc_train.export --checkpoint "$BEST" --out models/gaussloc.onnx
# The ellipse calibration (the network's shape-bias correction, src/calibration.rs) and the
# centre's uncertainty, fitted on the validation split and written into the file:
# docs/ACCURACY.md, "Ellipse calibration" and "The centre's uncertainty".
target/release/gaussloc calibrate --data "$DATA" --split validation --model models/gaussloc.onnx \
    --out "$RUN/ellipse_calibration.json" --centre-out "$RUN/centre_uncertainty.json"
.venv/bin/python -m gaussloc_train.calibration --model models/gaussloc.onnx --calibration "$RUN/ellipse_calibration.json" \
    --centre-uncertainty "$RUN/centre_uncertainty.json"
