#!/usr/bin/env python3
"""Golden CDR fixtures for gaussloc's Rust message types, made with an independent encoder.

Serializes one fixed, non-trivial instance of every message type with ``rosbags`` (typestore
ROS2_JAZZY, plus the gaussloc_msgs types registered from the repository's ``msg/msg/*.msg``)
to ``tests/fixtures/cdr/<pkg>__<Name>.cdr``. The Rust test ``tests/msgs.rs`` builds the same
instances and asserts byte equality.

    python tests/python/make_cdr_fixtures.py           # (re)write the fixtures
    python tests/python/make_cdr_fixtures.py --check   # exit 1 if a fixture is out of date

Float values are chosen to be exactly representable where they are float32.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

ROOT = Path(__file__).resolve().parents[2]
MSG_DIR = ROOT / "msg" / "msg"
FIXTURE_DIR = ROOT / "tests" / "fixtures" / "cdr"
GAUSSLOC_TYPES = ("GaussianEllipse", "EllipsoidEstimate")
#: vision_msgs 4.x (Humble and later; `ros2 interface show`, comments left out), in no rosbags
#: store: written out here, apart from the Rust side's definition files, so that a slip in
#: either shows as a fixture mismatch.
VISION_MSGS = {
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": "ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n",
    "vision_msgs/msg/Detection2D": "std_msgs/Header header\nObjectHypothesisWithPose[] results\nBoundingBox2D bbox\nstring id\n",
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\nDetection2D[] detections\n",
}


def typestore():
    """The Jazzy typestore with gaussloc_msgs registered from our .msg files."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name in GAUSSLOC_TYPES:
        text = (MSG_DIR / f"{name}.msg").read_text()
        types.update(get_types_from_msg(text, f"gaussloc_msgs/msg/{name}"))
    # bond/msg/Status is in no rosbags store: our definition file (the .msg of ros/bond_core).
    text = (ROOT / "src" / "msgs" / "definitions" / "bond__Status.msg").read_text()
    types.update(get_types_from_msg(text, "bond/msg/Status"))
    for name, text in VISION_MSGS.items():
        types.update(get_types_from_msg(text, name))
    ts.register(types)
    return ts


def instances(ts) -> dict[str, object]:
    """One instance per type, keyed by ROS type name. Mirror of `fixture_instances` in tests/msgs.rs."""
    T = ts.types
    u8 = lambda b: np.frombuffer(bytes(b), dtype=np.uint8)  # noqa: E731
    f64 = lambda xs: np.array(xs, dtype=np.float64)  # noqa: E731

    time = T["builtin_interfaces/msg/Time"](sec=1_700_000_000, nanosec=123_456_789)
    duration = T["builtin_interfaces/msg/Duration"](sec=-2, nanosec=500_000_000)

    def header(frame):
        return T["std_msgs/msg/Header"](stamp=time, frame_id=frame)

    color = T["std_msgs/msg/ColorRGBA"](r=0.25, g=0.5, b=0.75, a=1.0)
    image = T["sensor_msgs/msg/Image"](
        header=header("cam"), height=3, width=5, encoding="mono8", is_bigendian=0, step=5,
        data=u8((i * 17) % 256 for i in range(15)),
    )
    compressed = T["sensor_msgs/msg/CompressedImage"](
        header=header("cam"), format="png", data=u8(b"\x89PNG\r\n\x1a\n\x00\x01\x02"),
    )
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=1, y_offset=2, height=3, width=4, do_rectify=True)
    camera_info = T["sensor_msgs/msg/CameraInfo"](
        header=header("cam"), height=480, width=640, distortion_model="plumb_bob",
        d=f64([-0.25, 0.125, 0.001, -0.002, 0.0]),
        k=f64([500.0, 0.0, 319.5, 0.0, 501.0, 239.5, 0.0, 0.0, 1.0]),
        r=f64([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
        p=f64([500.0, 0.0, 319.5, 0.0, 0.0, 501.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]),
        binning_x=1, binning_y=2,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=10, y_offset=20, height=100, width=200, do_rectify=True),
    )
    point = T["geometry_msgs/msg/Point"](x=1.5, y=-2.25, z=3.0e8)
    quaternion = T["geometry_msgs/msg/Quaternion"](x=0.5, y=-0.5, z=0.5, w=0.5)
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.7071067811865476, w=0.7071067811865476),
    )
    pose_stamped = T["geometry_msgs/msg/PoseStamped"](header=header("world"), pose=pose)
    pose_cov = T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=f64([i * 0.25 - 4.0 for i in range(36)]))
    pose_cov_stamped = T["geometry_msgs/msg/PoseWithCovarianceStamped"](header=header("world"), pose=pose_cov)
    vector3 = T["geometry_msgs/msg/Vector3"](x=0.1, y=0.2, z=0.3)
    uv = T["visualization_msgs/msg/UVCoordinate"](u=0.25, v=0.75)
    mesh_file = T["visualization_msgs/msg/MeshFile"](filename="target.stl", data=u8(b"solid x\n"))

    def marker(marker_id, action):
        return T["visualization_msgs/msg/Marker"](
            header=header("world"), ns="gaussloc", id=marker_id, type=2, action=action, pose=pose,
            scale=T["geometry_msgs/msg/Vector3"](x=2.0, y=1.0, z=0.5),
            color=T["std_msgs/msg/ColorRGBA"](r=0.0, g=1.0, b=0.0, a=0.5),
            lifetime=T["builtin_interfaces/msg/Duration"](sec=1, nanosec=500_000_000),
            frame_locked=True,
            points=[T["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=3.0), T["geometry_msgs/msg/Point"](x=-1.0, y=-2.0, z=-3.0)],
            colors=[color],
            texture_resource="",
            texture=T["sensor_msgs/msg/CompressedImage"](header=header("tex"), format="jpeg", data=u8(b"\xff\xd8\xff")),
            uv_coordinates=[uv],
            text="target",
            mesh_resource="package://gaussloc/mesh.stl",
            mesh_file=T["visualization_msgs/msg/MeshFile"](filename="m.stl", data=u8(b"abc")),
            mesh_use_embedded_materials=True,
        )

    ellipse = T["gaussloc_msgs/msg/GaussianEllipse"](
        header=header("cam"), mean=f64([320.25, 240.5]), covariance=f64([16.0, 2.0, 2.0, 9.0]),
        semi_major=4.2, semi_minor=2.9, angle=0.3, confidence=0.95, truncated=True,
        image_width=640, image_height=480,
    )
    ellipsoid = T["gaussloc_msgs/msg/EllipsoidEstimate"](
        header=header("world"), pose=pose, semi_axes=T["geometry_msgs/msg/Vector3"](x=1.5, y=1.0, z=0.5),
        num_views=4, position_covariance=f64([0.01, 0.0, 0.0, 0.0, 0.02, 0.0, 0.0, 0.0, 0.03]),
        orientation_covariance=f64([0.0025, 0.0005, 0.0, 0.0005, 0.004, 0.0, 0.0, 0.0, 0.25]),
        residual=0.75, baseline_angle=0.5,
    )
    key_value = T["diagnostic_msgs/msg/KeyValue"](key="frames failed", value="2")
    status = T["diagnostic_msgs/msg/DiagnosticStatus"](
        level=1, name="gaussloc: pipeline", message="2 of 10 frames failed", hardware_id="cam",
        values=[key_value, T["diagnostic_msgs/msg/KeyValue"](key="model", value="models/gaussloc.onnx")],
    )
    diagnostics = T["diagnostic_msgs/msg/DiagnosticArray"](
        header=header(""),
        status=[status, T["diagnostic_msgs/msg/DiagnosticStatus"](
            level=0, name="gaussloc: ellipsoid", message="", hardware_id="",
            values=[T["diagnostic_msgs/msg/KeyValue"](key="views in window", value="")])],
    )
    state = T["lifecycle_msgs/msg/State"](id=2, label="inactive")
    transition = T["lifecycle_msgs/msg/Transition"](id=3, label="activate")
    activating = T["lifecycle_msgs/msg/State"](id=13, label="activating")
    description = T["lifecycle_msgs/msg/TransitionDescription"](
        transition=transition, start_state=state, goal_state=activating)
    event = T["lifecycle_msgs/msg/TransitionEvent"](
        timestamp=1_765_432_100_123_456_789, transition=transition, start_state=state,
        goal_state=activating)
    bond = T["bond/msg/Status"](
        header=header(""), id="gaussloc", instance_id="0b5c2f4e-9d3a-4c1e-8f7a-2d6b1e9c4a70",
        active=True, heartbeat_timeout=4.0, heartbeat_period=0.1,
    )
    transform = T["geometry_msgs/msg/Transform"](
        translation=T["geometry_msgs/msg/Vector3"](x=0.5, y=-1.25, z=10.0),
        rotation=T["geometry_msgs/msg/Quaternion"](x=0.5, y=-0.5, z=0.5, w=0.5),
    )
    transform_stamped = T["geometry_msgs/msg/TransformStamped"](
        header=header("target"), child_frame_id="camera_optical", transform=transform)
    tf = T["tf2_msgs/msg/TFMessage"](transforms=[
        transform_stamped,
        T["geometry_msgs/msg/TransformStamped"](
            header=header("chaser"), child_frame_id="camera", transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=0.1, y=0.2, z=0.3),
                rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))),
    ])
    point2d = T["vision_msgs/msg/Point2D"](x=240.5, y=-150.25)
    pose2d = T["vision_msgs/msg/Pose2D"](position=point2d, theta=0.5)
    bbox = T["vision_msgs/msg/BoundingBox2D"](center=pose2d, size_x=40.0, size_y=12.5)
    hypothesis = T["vision_msgs/msg/ObjectHypothesis"](class_id="target", score=0.875)
    hypothesis_with_pose = T["vision_msgs/msg/ObjectHypothesisWithPose"](hypothesis=hypothesis, pose=pose_cov)
    detection = T["vision_msgs/msg/Detection2D"](
        header=header("camera_optical"), results=[hypothesis_with_pose, hypothesis_with_pose], bbox=bbox, id="7")
    detections = T["vision_msgs/msg/Detection2DArray"](
        header=header("camera_optical"),
        detections=[detection, T["vision_msgs/msg/Detection2D"](header=header(""), results=[hypothesis_with_pose], bbox=bbox, id="")])
    image_marker = T["visualization_msgs/msg/ImageMarker"](
        header=header("camera_optical"), ns="gaussloc", id=3, type=3, action=0,
        position=T["geometry_msgs/msg/Point"](x=240.5, y=150.5, z=0.0), scale=2.0,
        outline_color=T["std_msgs/msg/ColorRGBA"](r=1.0, g=0.25, b=0.25, a=1.0), filled=1,
        fill_color=T["std_msgs/msg/ColorRGBA"](r=1.0, g=0.25, b=0.25, a=0.125),
        lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=250_000_000),
        points=[T["geometry_msgs/msg/Point"](x=260.5, y=150.5, z=0.0), T["geometry_msgs/msg/Point"](x=240.5, y=162.5, z=0.0),
                T["geometry_msgs/msg/Point"](x=220.5, y=150.5, z=0.0)],
        outline_colors=[color],
    )
    return {
        "builtin_interfaces/msg/Time": time,
        "builtin_interfaces/msg/Duration": duration,
        "std_msgs/msg/Header": header("camera_optical"),
        "std_msgs/msg/ColorRGBA": color,
        "sensor_msgs/msg/Image": image,
        "sensor_msgs/msg/CompressedImage": compressed,
        "sensor_msgs/msg/CameraInfo": camera_info,
        "sensor_msgs/msg/RegionOfInterest": roi,
        "geometry_msgs/msg/Point": point,
        "geometry_msgs/msg/Quaternion": quaternion,
        "geometry_msgs/msg/Pose": pose,
        "geometry_msgs/msg/PoseStamped": pose_stamped,
        "geometry_msgs/msg/PoseWithCovariance": pose_cov,
        "geometry_msgs/msg/PoseWithCovarianceStamped": pose_cov_stamped,
        "geometry_msgs/msg/Vector3": vector3,
        "visualization_msgs/msg/UVCoordinate": uv,
        "visualization_msgs/msg/MeshFile": mesh_file,
        "visualization_msgs/msg/Marker": marker(7, 0),
        "visualization_msgs/msg/MarkerArray": T["visualization_msgs/msg/MarkerArray"](markers=[marker(7, 0), marker(8, 2)]),
        "gaussloc_msgs/msg/GaussianEllipse": ellipse,
        "gaussloc_msgs/msg/EllipsoidEstimate": ellipsoid,
        "diagnostic_msgs/msg/KeyValue": key_value,
        "diagnostic_msgs/msg/DiagnosticStatus": status,
        "diagnostic_msgs/msg/DiagnosticArray": diagnostics,
        "lifecycle_msgs/msg/State": state,
        "lifecycle_msgs/msg/Transition": transition,
        "lifecycle_msgs/msg/TransitionDescription": description,
        "lifecycle_msgs/msg/TransitionEvent": event,
        "bond/msg/Status": bond,
        "geometry_msgs/msg/Transform": transform,
        "geometry_msgs/msg/TransformStamped": transform_stamped,
        "tf2_msgs/msg/TFMessage": tf,
        "visualization_msgs/msg/ImageMarker": image_marker,
        "vision_msgs/msg/Point2D": point2d,
        "vision_msgs/msg/Pose2D": pose2d,
        "vision_msgs/msg/BoundingBox2D": bbox,
        "vision_msgs/msg/ObjectHypothesis": hypothesis,
        "vision_msgs/msg/ObjectHypothesisWithPose": hypothesis_with_pose,
        "vision_msgs/msg/Detection2D": detection,
        "vision_msgs/msg/Detection2DArray": detections,
    }


def fixture_path(type_name: str) -> Path:
    pkg, _, name = type_name.split("/")
    return FIXTURE_DIR / f"{pkg}__{name}.cdr"


def fixtures() -> dict[Path, bytes]:
    """The fixture files' expected contents."""
    ts = typestore()
    return {fixture_path(t): bytes(ts.serialize_cdr(m, t)) for t, m in instances(ts).items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only check that the fixtures are up to date")
    args = parser.parse_args()
    stale = []
    for path, data in fixtures().items():
        if args.check:
            if not path.exists() or path.read_bytes() != data:
                stale.append(path)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
    if stale:
        print("out of date:", *map(str, stale), sep="\n  ", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
