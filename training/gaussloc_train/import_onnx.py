"""Recover a trainable checkpoint from an exported ONNX model (the inverse of export.py).

    python -m gaussloc_train.import_onnx --onnx models/gaussloc.onnx --data data/sim6k \
        --out runs/from-onnx/best.pt [--decoder-channels 128,64,32,16,16]

Why this exists: training checkpoints are build outputs (not in git) and nothing on the training
machine outlives a session, so the ONNX file in ``models/`` is the only trained state that
survives.  This turns it back into a ``--init`` checkpoint so the next session continues training
the shipped model instead of starting over.

The TorchScript exporter folds every BatchNorm into the convolution before it (eval mode), so
the graph holds ``W_f = s·W`` and ``b_f = β − s·μ`` with ``s = γ/√(v + ε)`` but not γ, β, μ, v
separately.  Any choice of (μ, v) with ``γ = √(v + ε)``, ``β = b_f + μ`` reproduces the eval-mode
function exactly when the convolution is given ``W_f`` (and no bias of its own).  We choose μ, v
as the per-channel mean and variance of ``W_f·x`` over calibration images from the training
split: then a training step's batch statistics are close to the running ones, and BatchNorm in
train mode behaves as it did before export.  Unfolded parameters (the squeeze-excitation
convolutions, the head's bias) keep their names in the graph and are copied by name.

The result is checked: onnxruntime on the ONNX file and torch (eval) on the recovered weights
must agree on the calibration images, or the command fails.
"""

import argparse
import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import numpy_helper

from .data import GaussDataset
from .model import build_model, check_size
from .train import parse_size


class ImportError_(RuntimeError):
    """The ONNX graph does not match the network its metadata and arguments describe."""


def read_metadata(proto) -> dict[str, str]:
    return {p.key: p.value for p in proto.metadata_props}


def onnx_convs(proto) -> list[tuple[str, np.ndarray, np.ndarray | None]]:
    """The graph's Conv nodes in graph (= trace) order: (node name, weight, bias)."""
    inits = {t.name: numpy_helper.to_array(t) for t in proto.graph.initializer}
    # Constant nodes may hold folded weights too.
    for node in proto.graph.node:
        if node.op_type == "Constant":
            for attr in node.attribute:
                if attr.name == "value":
                    inits[node.output[0]] = numpy_helper.to_array(attr.t)
    convs = []
    for node in proto.graph.node:
        if node.op_type == "BatchNormalization":
            raise ImportError_(f"{node.name}: BatchNormalization left unfolded; this importer expects "
                               "an eval-mode TorchScript export (export.py)")
        if node.op_type != "Conv":
            continue
        if node.input[1] not in inits:
            raise ImportError_(f"Conv {node.name}: weight {node.input[1]!r} is not a constant")
        w = inits[node.input[1]]
        b = inits.get(node.input[2]) if len(node.input) > 2 and node.input[2] else None
        convs.append((node.name, w, b))
    return convs


def execution_order(model: torch.nn.Module, x: torch.Tensor) -> list[tuple[str, torch.nn.Module]]:
    """Conv2d and BatchNorm2d modules in the order the forward pass calls them."""
    order, hooks = [], []
    for name, mod in model.named_modules():
        if isinstance(mod, (torch.nn.Conv2d, torch.nn.BatchNorm2d)):
            hooks.append(mod.register_forward_hook(lambda m, i, o, n=name: order.append((n, m))))
    with torch.no_grad():
        model(x)
    for h in hooks:
        h.remove()
    seen = set()
    for name, _ in order:
        if name in seen:
            # A module called twice would be calibrated on its last call only.
            raise ImportError_(f"{name} is called more than once per forward pass: cannot pair it")
        seen.add(name)
    return order


def pair_convs_with_batchnorms(order):
    """[(conv name, conv, bn name | None, bn | None)]: a BatchNorm called right after a
    convolution normalises that convolution's output (conv → BN → activation everywhere in
    smp's encoders and MA-Net's decoder); any other BatchNorm cannot be recovered."""
    pairs, i = [], 0
    while i < len(order):
        name, mod = order[i]
        if isinstance(mod, torch.nn.BatchNorm2d):
            raise ImportError_(f"BatchNorm {name} does not follow a convolution: cannot unfold it")
        bn = None
        if i + 1 < len(order) and isinstance(order[i + 1][1], torch.nn.BatchNorm2d):
            bn = order[i + 1]
            if bn[1].num_features != mod.out_channels:
                raise ImportError_(f"{bn[0]} has {bn[1].num_features} channels, {name} {mod.out_channels}")
            i += 1
        pairs.append((name, mod, *(bn or (None, None))))
        i += 1
    return pairs


def calibration_batch(data: Path, net_size, resize: str, count: int) -> torch.Tensor:
    ds = GaussDataset(data, "train", net_size, resize, augment_cfg=None, max_items=count)
    return torch.stack([ds[i]["image"] for i in range(len(ds))])


def recover(onnx_path: Path, data: Path, decoder_channels, calibration_images: int = 64):
    """Returns (checkpoint dict, max |Δ logits| against onnxruntime, max |logit|).  The caller
    judges the difference (``main`` refuses beyond ``--atol``)."""
    proto = onnx.load(str(onnx_path))
    meta = read_metadata(proto)
    for key in ("gaussloc.encoder", "gaussloc.input_width", "gaussloc.input_height", "gaussloc.resize"):
        if key not in meta:
            raise ImportError_(f"{onnx_path}: metadata has no {key}")
    if "gaussloc.decoder_channels" in meta:
        from_meta = tuple(int(c) for c in meta["gaussloc.decoder_channels"].split(","))
        if decoder_channels is not None and tuple(decoder_channels) != from_meta:
            raise ImportError_(f"{onnx_path}: metadata says decoder channels {from_meta}, "
                               f"--decoder-channels {tuple(decoder_channels)}")
        decoder_channels = from_meta
    if decoder_channels is None:
        raise ImportError_(f"{onnx_path}: no gaussloc.decoder_channels metadata; pass --decoder-channels")
    w, h = int(meta["gaussloc.input_width"]), int(meta["gaussloc.input_height"])
    check_size(w, h)
    model = build_model(meta["gaussloc.encoder"], 1, tuple(decoder_channels))
    model.eval()

    x = calibration_batch(data, (w, h), meta["gaussloc.resize"], calibration_images)
    pairs = pair_convs_with_batchnorms(execution_order(model, x[:1]))
    convs = onnx_convs(proto)
    if len(convs) != len(pairs):
        raise ImportError_(f"{onnx_path}: {len(convs)} Conv nodes, the network has {len(pairs)} convolutions")

    state = model.state_dict()
    inits = {t.name: numpy_helper.to_array(t) for t in proto.graph.initializer}
    # Parameters the exporter left unfolded keep their state-dict names.
    for key in state:
        if key in inits and tuple(inits[key].shape) == tuple(state[key].shape):
            state[key] = torch.from_numpy(inits[key].copy())
    model.load_state_dict(state)

    folded = []
    with torch.no_grad():
        for (node, wf, bf), (cname, conv, bname, bn) in zip(convs, pairs):
            if tuple(wf.shape) != tuple(conv.weight.shape):
                raise ImportError_(f"Conv {node} weight {wf.shape} != {cname}.weight {tuple(conv.weight.shape)}")
            conv.weight.copy_(torch.from_numpy(np.array(wf)))
            bias = torch.zeros(conv.out_channels) if bf is None else torch.from_numpy(bf.copy())
            if bn is None:
                if conv.bias is None:
                    if bf is not None and np.any(bf != 0):
                        raise ImportError_(f"Conv {node} has a bias, {cname} has none and no BatchNorm")
                else:
                    conv.bias.copy_(bias)
            else:
                if conv.bias is not None:
                    conv.bias.zero_()
                folded.append((conv, bn, bias))

    # Calibrate each unfolded BatchNorm on the outputs of its convolution (W_f·x, no bias).
    stats, hooks = {}, []
    for conv, bn, _ in folded:
        def hook(m, i, o, key=id(bn)):
            o = o.double()
            stats[key] = (o.mean(dim=(0, 2, 3)), o.var(dim=(0, 2, 3), unbiased=False))
        hooks.append(conv.register_forward_hook(hook))
    # The BatchNorms must pass the folded bias through while the statistics are taken.
    with torch.no_grad():
        for _, bn, bias in folded:
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
            bn.weight.fill_(1.0)
            bn.bias.copy_(bias)
        model(x)
        for h_ in hooks:
            h_.remove()
        for _, bn, bias in folded:
            mean, var = stats[id(bn)]
            bn.running_mean.copy_(mean.float())
            bn.running_var.copy_(var.float())
            bn.weight.copy_(torch.sqrt(var + bn.eps).float())
            bn.bias.copy_((bias.double() + mean).float())
        ref = model(x).numpy()

    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    input_name = meta.get("gaussloc.input_name", "image")
    got = np.concatenate([sess.run(None, {input_name: x[i:i + 1].numpy()})[0] for i in range(len(x))])
    diff = float(np.abs(got - ref).max())
    scale = float(np.abs(got).max())

    args = {
        "encoder": meta["gaussloc.encoder"],
        "decoder_channels": ",".join(str(c) for c in decoder_channels),
        "net_size": f"{w}x{h}",
        "resize": meta["gaussloc.resize"],
        "loss": meta.get("gaussloc.loss", "w+js"),
        "seed": int(meta.get("gaussloc.seed", 0)),
    }
    ckpt = {
        "model": {k: v.cpu() for k, v in model.state_dict().items()},
        "args": args,
        "train_images": int(meta.get("gaussloc.train_images", 0)),
        "imported_from": str(onnx_path),
        "import_check": {"max_abs_diff": diff, "max_abs_logit": scale, "images": len(x)},
    }
    return ckpt, diff, scale


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--onnx", required=True, help="exported model (models/gaussloc.onnx)")
    ap.add_argument("--data", required=True, help="data set whose training split calibrates BatchNorm")
    ap.add_argument("--out", required=True, help="checkpoint to write (a --init for train)")
    ap.add_argument("--decoder-channels", default=None,
                    help="e.g. 128,64,32,16,16; needed when the ONNX metadata does not say")
    ap.add_argument("--calibration-images", type=int, default=64)
    ap.add_argument("--atol", type=float, default=1e-3, help="relative to max(1, max |logit|)")
    args = ap.parse_args(argv)
    dec = None if args.decoder_channels is None else [int(c) for c in args.decoder_channels.split(",")]
    try:
        ckpt, diff, scale = recover(Path(args.onnx), Path(args.data), dec, args.calibration_images)
    except (ImportError_, ValueError) as e:
        raise SystemExit(f"import_onnx: {e}")
    if diff > args.atol * max(1.0, scale):
        raise SystemExit(f"import_onnx: recovered weights differ from {args.onnx}: "
                         f"max |Δ logits| = {diff:g} (max |logit| {scale:g})")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(ckpt, out)
    print(json.dumps({"out": str(out), "max_abs_diff": diff, "max_abs_logit": scale}))
    return out


if __name__ == "__main__":
    main()
