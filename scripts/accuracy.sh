#!/usr/bin/env bash
# Reproduces every figure of docs/ACCURACY.md from the bundled model and the simulated data set
# (rendered by training/jobs/data.sh if absent). Writes its outputs under runs/accuracy/.
#   scripts/accuracy.sh [MODEL]        (after scripts/setup.sh)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
MODEL="${1:-models/gaussloc.onnx}"
DATA="${DATA:-data/sim6k}"
OUT="${OUT:-runs/accuracy}"
BIN=target/release/gaussloc
mkdir -p "$OUT"
[ -f "$DATA/labels/test.json" ] || DATA="$DATA" training/jobs/data.sh

# Tables I/II layout on the held-out test split (never read by training).
"$BIN" predict --data "$DATA" --split test --model "$MODEL" --threads 1 --out "$OUT/pred_test.json"
# The extraction with the opt-in adaptive moments (adaptive_sigmas 2), with the opt-in test-time
# flip averaging, with both, and without the default truncation-aware extraction (plain E-DSNT,
# the paper's).
"$BIN" predict --data "$DATA" --split test --model "$MODEL" --threads 1 --adaptive-sigmas 2 \
    --out "$OUT/pred_test_adaptive.json"
"$BIN" predict --data "$DATA" --split test --model "$MODEL" --threads 1 --flip-average \
    --out "$OUT/pred_test_flip.json"
"$BIN" predict --data "$DATA" --split test --model "$MODEL" --threads 1 --adaptive-sigmas 2 --flip-average \
    --out "$OUT/pred_test_adaptive_flip.json"
"$BIN" predict --data "$DATA" --split test --model "$MODEL" --threads 1 --no-truncation-aware \
    --out "$OUT/pred_test_plain.json"
# Without the model's ellipse calibration (E-DSNT's Gaussians as extracted), and the
# calibration and the centre's uncertainty refitted on the validation split (it prints that
# split before and after, and the test split, held out).
"$BIN" predict --data "$DATA" --split test --model "$MODEL" --threads 1 --no-ellipse-calibration \
    --out "$OUT/pred_test_uncalibrated.json"
"$BIN" calibrate --data "$DATA" --split validation --model "$MODEL" --threads 1 \
    --out "$OUT/ellipse_calibration.json" --centre-out "$OUT/centre_uncertainty.json" --holdout test \
    | tee "$OUT/calibration_validation.md"
"$BIN" evaluate --truth "$DATA/labels/test.json" --camera "$DATA/camera.json" \
    --pred "$OUT/pred_test.json" --name "Ours (bundled model), truncation-aware" \
    --pred "$OUT/pred_test_adaptive.json" --name "Ours (bundled model), + adaptive moments" \
    --pred "$OUT/pred_test_flip.json" --name "Ours (bundled model), + flip averaging" \
    --pred "$OUT/pred_test_adaptive_flip.json" --name "Ours (bundled model), + adaptive + flip" \
    --pred "$OUT/pred_test_plain.json" --name "Ours (bundled model), plain E-DSNT" \
    --pred "$OUT/pred_test_uncalibrated.json" --name "Ours (bundled model), without the ellipse calibration" \
    --poses "$DATA/test.json" --rubino-ellipse-box --json "$OUT/table.json" | tee "$OUT/table.md"
# The same model's rows by range and by background (where it fails: docs/ACCURACY.md).
"$BIN" evaluate --truth "$DATA/labels/test.json" --camera "$DATA/camera.json" \
    --pred "$OUT/pred_test.json" --name "Ours" --pred "$OUT/pred_test_adaptive.json" \
    --name "Ours + adaptive" --pred "$OUT/pred_test_adaptive_flip.json" \
    --name "Ours + adaptive + flip" --poses "$DATA/test.json" --breakdown \
    --json "$OUT/breakdown.json" | grep -v '^| Rubino' | tee "$OUT/breakdown.md"
printf '/**:\n  ros__parameters:\n    adaptive_sigmas: 2.0\n' > "$OUT/adaptive.yaml"
printf '/**:\n  ros__parameters:\n    adaptive_sigmas: 2.0\n    flip_average: true\n' > "$OUT/adaptive_flip.yaml"
printf '/**:\n  ros__parameters:\n    ellipse_calibration: false\n' > "$OUT/uncalibrated.yaml"

# Figure: predicted (red) vs true (green) ellipses.
.venv/bin/python training/tools/ellipse_figure.py --data "$DATA" --split test \
    --truth "$DATA/labels/test.json" --pred "$OUT/pred_test.json" --out docs/figures/test_ellipses.png

# Table III: triangulation from the fly-around, with the true ellipses (control) and the model's.
# tri NAME ARGS: one run of 200 subsets of 50 views into $OUT/tri_NAME.{md,json}. With the
# model's ellipses a recording may keep fewer views than --size: that alone is no failure (the
# table says so); any other failure stops the script.
tri() {
    local name="$1"
    shift
    local err="$OUT/tri_$name.err"
    if ! "$BIN" triangulate "$@" --subsets 200 --size 50 --json "$OUT/tri_$name.json" 2> "$err" \
        | tee "$OUT/tri_$name.md"; then
        cat "$err" >&2
        grep -q "fewer than --size" "$err" || exit 1
        cat "$err" >> "$OUT/tri_$name.md"
        return 0
    fi
    cat "$err" >&2
}
for s in flyaround tumbling; do
    "$BIN" replay "recordings/$s.mcap" --model "$MODEL" -o "$OUT/$s.gaussloc.mcap" -q --no-progress \
        | tee "$OUT/replay_$s.md"
    "$BIN" triangulate --recording "recordings/$s.mcap" --subsets 200 --size 50 --json "$OUT/tri_${s}_control.json" \
        | tee "$OUT/tri_${s}_control.md"
    tri "${s}_model" --recording "recordings/$s.mcap" --ellipses "$OUT/$s.gaussloc.mcap"
    # The refinement as plain least squares (the default is a 3-px Cauchy loss).
    tri "${s}_model_ls" --recording "recordings/$s.mcap" --ellipses "$OUT/$s.gaussloc.mcap" --robust-scale-px 0
    # With the target's dimensions known (the refinement fits centre and orientation only).
    tri "${s}_model_known" --recording "recordings/$s.mcap" --ellipses "$OUT/$s.gaussloc.mcap" --known-dimensions 0.80,0.75,0.32
    # Without the ellipse calibration.
    "$BIN" replay "recordings/$s.mcap" --model "$MODEL" --params-file "$OUT/uncalibrated.yaml" \
        -o "$OUT/$s.uncalibrated.gaussloc.mcap" -q --no-progress | tee "$OUT/replay_${s}_uncalibrated.md"
    tri "${s}_model_uncalibrated" --recording "recordings/$s.mcap" --ellipses "$OUT/$s.uncalibrated.gaussloc.mcap"
    tri "${s}_model_uncalibrated_known" --recording "recordings/$s.mcap" --ellipses "$OUT/$s.uncalibrated.gaussloc.mcap" --known-dimensions 0.80,0.75,0.32
    # With the adaptive moments.
    "$BIN" replay "recordings/$s.mcap" --model "$MODEL" --params-file "$OUT/adaptive.yaml" \
        -o "$OUT/$s.adaptive.gaussloc.mcap" -q --no-progress | tee "$OUT/replay_${s}_adaptive.md"
    tri "${s}_model_adaptive" --recording "recordings/$s.mcap" --ellipses "$OUT/$s.adaptive.gaussloc.mcap"
    # With the adaptive moments and the flip averaging.
    "$BIN" replay "recordings/$s.mcap" --model "$MODEL" --params-file "$OUT/adaptive_flip.yaml" \
        -o "$OUT/$s.adaptive_flip.gaussloc.mcap" -q --no-progress | tee "$OUT/replay_${s}_adaptive_flip.md"
    tri "${s}_model_adaptive_flip" --recording "recordings/$s.mcap" --ellipses "$OUT/$s.adaptive_flip.gaussloc.mcap"
done
"$BIN" triangulate --recording recordings/approach.mcap --subsets 200 --size 50 \
    --json "$OUT/tri_approach_control.json" | tee "$OUT/tri_approach_control.md"
