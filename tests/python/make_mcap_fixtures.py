#!/usr/bin/env python3
"""MCAP files written by independent ROS 2 tools, for the Rust reader's compatibility tests.

    python tests/python/make_mcap_fixtures.py

writes
* ``tests/fixtures/mcap/rosbags.mcap``: a rosbag2 (version 9, MCAP storage) bag written by
  ``rosbags.rosbag2.Writer``: QoS metadata, ``rosbag2`` metadata record, sequence 0;
* ``tests/fixtures/mcap/mcap_ros2.mcap``: written by ``mcap_ros2.writer.Writer`` (zstd chunks,
  no QoS metadata).

Both hold 3 ``sensor_msgs/msg/Image`` (4x2 mono8, pixel value = 10 * i + x, stamp i s + 5 ns,
frame ``cam``) on ``/camera/image_raw`` and 3 ``gaussloc_msgs/msg/GaussianEllipse`` (mean
(i, 2 i), covariance [4, 0, 0, 1]) on ``/gaussloc/ellipse``, at log time i s + 5 ns + 1000.
``tests/recording.rs`` reads them.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import make_cdr_fixtures  # noqa: E402

OUT = make_cdr_fixtures.ROOT / "tests" / "fixtures" / "mcap"


def messages(ts):
    T = ts.types
    for i in range(3):
        stamp = T["builtin_interfaces/msg/Time"](sec=i, nanosec=5)
        header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="cam")
        image = T["sensor_msgs/msg/Image"](
            header=header, height=2, width=4, encoding="mono8", is_bigendian=0, step=4,
            data=np.array([10 * i + x for _ in range(2) for x in range(4)], dtype=np.uint8),
        )
        ellipse = T["gaussloc_msgs/msg/GaussianEllipse"](
            header=header, mean=np.array([float(i), 2.0 * i]), covariance=np.array([4.0, 0.0, 0.0, 1.0]),
            semi_major=2.0, semi_minor=1.0, angle=0.0, confidence=1.0, truncated=False,
            image_width=4, image_height=2,
        )
        t = i * 1_000_000_000 + 5 + 1000
        yield t, "/camera/image_raw", "sensor_msgs/msg/Image", image
        yield t, "/gaussloc/ellipse", "gaussloc_msgs/msg/GaussianEllipse", ellipse


def write_rosbags(ts, path: Path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.interfaces import (
        Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime,
    )

    inf = QosTime(sec=9223372036, nsec=854775807)
    sensor = Qos(
        history=QosHistory.KEEP_LAST, depth=5, reliability=QosReliability.BEST_EFFORT,
        durability=QosDurability.VOLATILE, deadline=inf, lifespan=inf,
        liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=inf,
        avoid_ros_namespace_conventions=False,
    )
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conns = {}
            for t, topic, type_name, msg in messages(ts):
                if topic not in conns:
                    qos = [sensor] if topic == "/camera/image_raw" else []
                    conns[topic] = w.add_connection(topic, type_name, typestore=ts, offered_qos_profiles=qos)
                w.write(conns[topic], t, bytes(ts.serialize_cdr(msg, type_name)))
        (mcap_file,) = bag.glob("*.mcap")
        shutil.copyfile(mcap_file, path)


def write_mcap_ros2(ts, path: Path):
    from mcap_ros2.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        schemas = {}
        for t, topic, type_name, msg in messages(ts):
            if type_name not in schemas:
                text, _ = ts.generate_msgdef(type_name, ros_version=2)
                schemas[type_name] = w.register_msgdef(type_name, text)
            w.write_message(topic, schemas[type_name], _as_dict(msg), log_time=t, publish_time=t)
        w.finish()


def _as_dict(msg):
    """rosbags message -> plain dict/list/bytes tree for mcap_ros2's writer."""
    if hasattr(msg, "__dataclass_fields__"):
        return {k: _as_dict(getattr(msg, k)) for k in msg.__dataclass_fields__ if k != "__msgtype__"}
    if isinstance(msg, np.ndarray):
        return bytes(msg) if msg.dtype == np.uint8 else msg.tolist()
    if isinstance(msg, list):
        return [_as_dict(x) for x in msg]
    return msg


def main() -> int:
    ts = make_cdr_fixtures.typestore()
    OUT.mkdir(parents=True, exist_ok=True)
    write_rosbags(ts, OUT / "rosbags.mcap")
    write_mcap_ros2(ts, OUT / "mcap_ros2.mcap")
    return 0


if __name__ == "__main__":
    sys.exit(main())
