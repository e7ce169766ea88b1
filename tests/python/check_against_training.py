"""Cross-check `gaussloc replay` against the training package's own inference path.

    PYTHONPATH=<repo>/training .venv/bin/python tests/python/check_against_training.py \
        --model MODEL.onnx [--binary target/debug/gaussloc] [--images DIR] [--count 8]

For each image (PNG files of DIR, or synthetic ones), the reference is what the training
pipeline feeds its network (``gaussloc_train.data``: PIL "L", ``NetTransform.resize_content``
(PIL bilinear), paste into a zero canvas, ``(x - mean) / std``), then onnxruntime, flat softmax,
E-DSNT and the inverse transform (``gaussloc_train.edsnt`` / ``transform``). The same images go
through `gaussloc replay` in an MCAP (written with rosbags); the script prints the largest
differences of the tensors' results (mean in px, covariance relative) and fails above the
tolerances (PIL rounds each resize pass to 8 bits, the Rust pre-processing does not).
"""

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from PIL import Image
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from gaussloc_train.edsnt import edsnt, flat_softmax, normalized_to_pixels
from gaussloc_train.transform import NetTransform

REPO = Path(__file__).resolve().parents[2]


def synthetic(i, w=320, h=200):
    yy, xx = np.mgrid[0:h, 0:w]
    cx, cy = 60 + 25 * i, 50 + 12 * i
    a, b, t = 40.0, 22.0, 0.3 + 0.2 * i
    u = np.cos(t) * (xx - cx) + np.sin(t) * (yy - cy)
    v = -np.sin(t) * (xx - cx) + np.cos(t) * (yy - cy)
    img = np.where((u / a) ** 2 + (v / b) ** 2 <= 1, 200, 25).astype(np.uint8)
    return Image.fromarray(img, "L")


def reference(model, meta, img):
    w, h = int(meta["gaussloc.input_width"]), int(meta["gaussloc.input_height"])
    t = NetTransform(img.width, img.height, w, h, mode=meta["gaussloc.resize"])
    scale = np.float32(float(meta["gaussloc.pixel_scale"]))
    mean, std = float(meta["gaussloc.mean"]), float(meta["gaussloc.std"])
    content = np.asarray(t.resize_content(img.convert("L")), dtype=np.float32) * scale
    x = ((t.paste(content) - mean) / std).astype(np.float32)[None, None]
    logits = model.run(None, {meta["gaussloc.input_name"]: x})[0]
    mu, sigma = edsnt(flat_softmax(torch.from_numpy(logits)))
    mu_px, sigma_px = normalized_to_pixels(mu, sigma, w, h)
    return t.gaussian_to_source(mu_px[0].numpy(), sigma_px[0].numpy())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--binary", default=str(REPO / "target" / "debug" / "gaussloc"))
    ap.add_argument("--images")
    ap.add_argument("--count", type=int, default=8)
    ap.add_argument("--mean-tol", type=float, default=0.5, help="px")
    ap.add_argument("--cov-tol", type=float, default=0.05, help="relative")
    args = ap.parse_args()

    meta = {p.key: p.value for p in onnx.load(args.model).metadata_props}
    if meta.get("gaussloc.color") != "gray":
        sys.exit("this check covers gray models")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    model = ort.InferenceSession(args.model, opts, providers=["CPUExecutionProvider"])
    if args.images:
        images = [Image.open(p) for p in sorted(Path(args.images).glob("*.png"))[: args.count]]
    else:
        images = [synthetic(i) for i in range(args.count)]

    ts = get_typestore(Stores.ROS2_JAZZY)
    Img, Header, Time = (ts.types[n] for n in ("sensor_msgs/msg/Image", "std_msgs/msg/Header",
                                                "builtin_interfaces/msg/Time"))
    with tempfile.TemporaryDirectory() as d:
        bag = Path(d) / "bag"
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            c = w.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=ts)
            for i, im in enumerate(images):
                g = np.asarray(im.convert("L"), dtype=np.uint8)
                msg = Img(header=Header(stamp=Time(sec=100 + i, nanosec=0), frame_id="cam"),
                          height=g.shape[0], width=g.shape[1], encoding="mono8", is_bigendian=0,
                          step=g.shape[1], data=g.reshape(-1))
                w.write(c, (100 + i) * 10**9, ts.serialize_cdr(msg, "sensor_msgs/msg/Image"))
        out = Path(d) / "out.mcap"
        subprocess.run([args.binary, "replay", str(bag / "bag.mcap"), "--model", args.model,
                        "--threads", "1", "-q", "--no-progress", "-o", str(out)], check=True)
        got = {}
        with AnyReader([out]) as r:
            for conn, _, raw in r.messages():
                e = r.deserialize(raw, conn.msgtype)
                got[e.header.stamp.sec] = (np.array(e.mean), np.array(e.covariance).reshape(2, 2))

    worst_mu, worst_cov = 0.0, 0.0
    for i, im in enumerate(images):
        mu_ref, sig_ref = reference(model, meta, im)
        mu, sig = got[100 + i]
        dmu = float(np.abs(mu - mu_ref).max())
        dcov = float(np.abs(sig - sig_ref).max() / np.abs(sig_ref).max())
        worst_mu, worst_cov = max(worst_mu, dmu), max(worst_cov, dcov)
        print(f"image {i}: ref mean {mu_ref.round(3)} rust {mu.round(3)}  |dmean| {dmu:.4f} px  cov rel {dcov:.2e}")
    print(f"worst: mean {worst_mu:.4f} px, covariance {worst_cov:.2e} relative")
    if worst_mu > args.mean_tol or worst_cov > args.cov_tol:
        sys.exit("FAIL: the Rust pipeline differs from the training pipeline")
    print("OK")


if __name__ == "__main__":
    main()
