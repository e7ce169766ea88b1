# The bundled model's recipe, sourced by bundled.sh and ablation.sh so that a change to it
# reaches both (the ablation trains its variants with stage 1 of this recipe).
# The network: MA-Net on efficientnet-b0 with a slimmer decoder, 256×160 letterboxed input.
NET_ARGS=(--encoder efficientnet-b0 --decoder-channels 128,64,32,16,16 --net-size 256x160 --resize letterbox)
# Every stage (lr, seed, loss and epochs per stage, in bundled.sh's STAGES).
STAGE_ARGS=(--batch-size 8 --lambda-js 1)
# Stage 1, from scratch (epochs and loss are the caller's): one-cycle to a peak lr of 2e-3.
STAGE1_ARGS=("${STAGE_ARGS[@]}" --lr 2e-3 --seed 0)
