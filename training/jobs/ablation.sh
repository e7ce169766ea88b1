#!/usr/bin/env bash
# The loss ablation of the paper's Table II (L_W + L_JS vs L_W only vs L_JS only) at a budget a
# 2-core CPU session can afford: each variant trained from scratch with stage 1 of the bundled
# model's recipe (training/jobs/bundled.sh) and the same seed, shortened to EPOCHS epochs, then
# scored on the held-out test split.  Comparable with each other, not with the bundled model
# (docs/ACCURACY.md gives its epochs).  Resumable: a finished variant is skipped, an interrupted one continues.
#   THREADS=2 training/jobs/ablation.sh         (from the repository root, after scripts/setup.sh)
# LOSSES picks the variants this invocation trains, so that they can run side by side on
# separate cores (what session 7 did after the first: LOSSES=w THREADS=1 ... & LOSSES=js
# THREADS=1 ...); the table is printed once all three are scored.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
source training/jobs/recipe.sh
DATA="${DATA:-data/sim6k}"
OUT="${OUT:-runs/ablation}"
EPOCHS="${EPOCHS:-2}"
LOSSES="${LOSSES:-w+js w js}"
BIN=target/release/gaussloc
DATA="$DATA" training/jobs/data.sh

for loss in $LOSSES; do
    run="$OUT/${loss/+/-}"
    if [ ! -f "$run/model.onnx" ]; then
        .venv/bin/python -m gaussloc_train.train --data "$DATA" --out "$run" "${NET_ARGS[@]}" "${STAGE1_ARGS[@]}" \
            --epochs "$EPOCHS" --loss "$loss" --threads "${THREADS:-2}" --resume --quiet < /dev/null
        .venv/bin/python -m gaussloc_train.export --checkpoint "$run/best.pt" --out "$run/model.onnx"
    fi
    [ -f "$run/pred_test.json" ] || "$BIN" predict --data "$DATA" --split test --model "$run/model.onnx" \
        --threads 1 --out "$run/pred_test.json"
done

for run in w-js w js; do
    [ -f "$OUT/$run/pred_test.json" ] || { echo "ablation: $OUT/$run not scored yet; table later"; exit 0; }
done
"$BIN" evaluate --truth "$DATA/labels/test.json" --camera "$DATA/camera.json" \
    --pred "$OUT/w-js/pred_test.json" --name "L_W + L_JS ($EPOCHS epochs)" \
    --pred "$OUT/w/pred_test.json" --name "L_W only ($EPOCHS epochs)" \
    --pred "$OUT/js/pred_test.json" --name "L_JS only ($EPOCHS epochs)" \
    --json "$OUT/table.json" | tee "$OUT/table.md"
