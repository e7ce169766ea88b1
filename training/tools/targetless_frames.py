"""Frames without the target, for seeing what the network makes of them: a recording of the
first image of a simulated recording followed by four images of the same size and encoding in
which no target is: black (the target out of view, or in eclipse), dark sensor noise, a
brightness gradient, and a frame half lit (a bright limb filling half of it).

    .venv/bin/python training/tools/targetless_frames.py --like recordings/tumbling.mcap \
        --out /tmp/targetless.mcap
    target/release/gaussloc replay /tmp/targetless.mcap --model models/gaussloc.onnx --no-progress

The replay prints each frame's ellipse and confidence (docs/NODE.md, "No target in view"): the
network always returns a Gaussian, so what it returns for these frames is what a consumer of
`/gaussloc/ellipse` receives when the target is not there.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer
from rosbags.typesys import Stores, get_typestore

IMAGE = "sensor_msgs/msg/Image"
TOPIC = "/camera/image_raw"
# In the order written, after the real frame.
KINDS = ("black", "noise", "gradient", "half_lit")


def targetless(shape: tuple[int, int], kind: str, seed: int = 0) -> np.ndarray:
    """An 8-bit image of `shape` (rows, bytes per row) with no target in it."""
    rows, cols = shape
    if kind == "black":
        return np.zeros(shape, np.uint8)
    if kind == "noise":
        return np.random.default_rng(seed).integers(0, 30, shape, dtype=np.uint8)
    if kind == "gradient":
        return np.tile(np.linspace(0, 200, cols), (rows, 1)).astype(np.uint8)
    if kind == "half_lit":
        return np.where(np.arange(cols)[None, :] < cols // 2, 180, 0).astype(np.uint8).repeat(rows, 0)
    raise ValueError(f"unknown kind {kind!r}")


def write(like: Path, out: Path) -> list[str]:
    """Writes the recording; returns the frames' names in order."""
    store = get_typestore(Stores.ROS2_JAZZY)
    with like.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = summary.schemas.values() if summary else []
        schema = next((s for s in schemas if s.name == IMAGE), None)
        first = next((m for _, _, m in reader.iter_messages(topics=[TOPIC])), None)
    if schema is None or first is None:
        raise SystemExit(f"{like}: no {IMAGE} on {TOPIC}")
    real = store.deserialize_cdr(first.data, IMAGE)
    if real.encoding not in ("mono8", "rgb8", "bgr8"):
        raise SystemExit(f"{like}: {TOPIC} is {real.encoding}; an 8-bit encoding is needed")
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    Image = store.types[IMAGE]
    shape = (real.height, real.step)
    frames = [("real", np.asarray(real.data, np.uint8).reshape(shape))]
    frames += [(k, targetless(shape, k)) for k in KINDS]
    with out.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="gaussloc targetless_frames.py")
        sid = w.register_schema(schema.name, schema.encoding, schema.data)
        cid = w.register_channel(TOPIC, "cdr", sid)
        for i, (_, pixels) in enumerate(frames):
            stamp = Time(sec=real.header.stamp.sec + i, nanosec=real.header.stamp.nanosec)
            msg = Image(
                header=Header(stamp=stamp, frame_id=real.header.frame_id),
                height=real.height,
                width=real.width,
                encoding=real.encoding,
                is_bigendian=real.is_bigendian,
                step=real.step,
                data=pixels.reshape(-1),
            )
            t = stamp.sec * 10**9 + stamp.nanosec
            w.add_message(cid, log_time=t, publish_time=t, data=store.serialize_cdr(msg, IMAGE))
        w.finish()
    return [name for name, _ in frames]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--like", type=Path, required=True, help="a recording with images on " + TOPIC)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    for i, name in enumerate(write(args.like, args.out)):
        print(f"frame {i}: {name}")


if __name__ == "__main__":
    main()
