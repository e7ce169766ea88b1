"""Heatmap regression network: MA-Net (Fan et al. 2020) from
segmentation-models-pytorch with one output channel of logits (paper §III-B).

The flat softmax and E-DSNT are applied outside the network (see edsnt.py) so
the exported ONNX graph outputs raw logits.
"""

import segmentation_models_pytorch as smp
import torch

# Lighter than the paper's resnet34; see training/README.md for the measured
# trade-off on 2 CPU cores.
DEFAULT_ENCODER = "resnet18"
# Network inputs must be divisible by 32 (five stride-2 stages in the encoder).
SIZE_MULTIPLE = 32


# smp's MAnet default; smaller values make tiny test models.
DEFAULT_DECODER_CHANNELS = (256, 128, 64, 32, 16)


def build_model(
    encoder: str = DEFAULT_ENCODER,
    in_channels: int = 1,
    decoder_channels: tuple[int, ...] = DEFAULT_DECODER_CHANNELS,
) -> torch.nn.Module:
    """MA-Net with a randomly initialised encoder (no weights can be downloaded)."""
    return smp.MAnet(
        encoder_name=encoder,
        encoder_weights=None,
        in_channels=in_channels,
        classes=1,
        decoder_channels=tuple(decoder_channels),
    )


def check_size(width: int, height: int) -> None:
    if width % SIZE_MULTIPLE or height % SIZE_MULTIPLE:
        raise ValueError(
            f"network size {width}x{height} must be divisible by {SIZE_MULTIPLE} for MA-Net"
        )


def count_parameters(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
