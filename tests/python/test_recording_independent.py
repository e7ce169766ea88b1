"""Independent readers (Python mcap + mcap_ros2, rosbags) accept gaussloc's MCAP recordings.

The recording is written by the Rust example `examples/write_sample_recording.rs`, run through
`cargo run`; see its doc comment for the expected contents.
"""

import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

ROOT = Path(__file__).resolve().parents[2]
N = 10
T0 = 1_700_000_000_000_000_000
TOPICS = {
    "/camera/image_raw": "sensor_msgs/msg/Image",
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/gaussloc/ellipse": "gaussloc_msgs/msg/GaussianEllipse",
    "/gaussloc/image_marker": "visualization_msgs/msg/ImageMarker",
    "/gaussloc/detections": "vision_msgs/msg/Detection2DArray",
    "/gaussloc/ellipsoid": "gaussloc_msgs/msg/EllipsoidEstimate",
    "/gaussloc/ellipsoid_pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "/gaussloc/markers": "visualization_msgs/msg/MarkerArray",
    "/target/pose": "geometry_msgs/msg/PoseStamped",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/gaussloc/transition_event": "lifecycle_msgs/msg/TransitionEvent",
    "/bond": "bond/msg/Status",
    "/tf": "tf2_msgs/msg/TFMessage",
}
COUNTS = {"/camera/image_raw": N, "/camera/camera_info": N, "/gaussloc/ellipse": N, "/gaussloc/image_marker": N,
          "/gaussloc/detections": N,
          "/gaussloc/ellipsoid": 2, "/gaussloc/ellipsoid_pose": 2, "/gaussloc/markers": N, "/target/pose": N,
          "/diagnostics": N, "/gaussloc/transition_event": 1, "/bond": 1,
          "/tf": N}
#: Message types no topic carries (a field of a service's response only): not in the sample.
SERVICE_ONLY = {"lifecycle_msgs/msg/TransitionDescription"}
#: The sample's PoseWithCovarianceStamped covariance (float64[36], beyond serde's derived arrays).
POSE_COVARIANCE = [0.0] * 36
for _k, _v in enumerate([0.01, 0.01, 0.04, 0.0025, 0.0025, 0.25]):
    POSE_COVARIANCE[7 * _k] = _v
POSE_COVARIANCE[5] = POSE_COVARIANCE[30] = 0.001


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rec") / "sample.mcap"
    subprocess.run(
        ["cargo", "run", "--quiet", "--example", "write_sample_recording", "--", str(out)],
        cwd=ROOT, check=True,
    )
    return out


def test_layout_with_python_mcap(recording):
    with recording.open("rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2"
        assert header.library == "gaussloc"
        summary = reader.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert set(by_topic) == set(TOPICS)
        for topic, channel in by_topic.items():
            schema = schemas[channel.schema_id]
            assert schema.name == TOPICS[topic]
            assert schema.encoding == "ros2msg"
            assert channel.message_encoding == "cdr"
            assert "offered_qos_profiles" in channel.metadata
        counts = {by_topic_id: n for by_topic_id, n in summary.statistics.channel_message_counts.items()}
        assert {c.topic: counts[c.id] for c in summary.channels.values()} == COUNTS
        qos = by_topic["/camera/image_raw"].metadata["offered_qos_profiles"]
        assert "reliability: best_effort" in qos and "depth: 5" in qos
        qos = by_topic["/gaussloc/ellipsoid"].metadata["offered_qos_profiles"]
        assert "reliability: reliable" in qos and "durability: transient_local" in qos
        assert "nsec: 854775807" in qos

        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert "serialized_metadata" in metadata["rosbag2"]

        seen = {t: 0 for t in TOPICS}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            i = seen[channel.topic]
            seen[channel.topic] += 1
            assert message.data[:4] == b"\x00\x01\x00\x00"
            assert message.sequence == i + 1
            if channel.topic == "/camera/image_raw":
                stamp = T0 + i * 100_000_000
                assert message.publish_time == stamp
                assert message.log_time == stamp + 1_000_000
                assert decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec == stamp
                assert decoded.header.frame_id == "camera_optical"
                assert (decoded.width, decoded.height, decoded.step) == (64, 48, 64)
                assert decoded.encoding == "mono8"
                pixels = np.frombuffer(bytes(decoded.data), dtype=np.uint8).reshape(48, 64)
                assert pixels[0, 0] == i % 256 and pixels[47, 63] == (47 + 63 + i) % 256
            elif channel.topic == "/gaussloc/ellipse":
                assert list(decoded.mean) == [20.0 + i, 24.0]
                assert list(decoded.covariance) == [16.0, 2.0, 2.0, 9.0]
                assert decoded.semi_major > decoded.semi_minor > 0
                assert decoded.confidence == 0.9
                assert (decoded.image_width, decoded.image_height) == (64, 48)
            elif channel.topic == "/gaussloc/ellipsoid_pose":
                assert list(decoded.pose.covariance) == POSE_COVARIANCE
                assert decoded.pose.pose.position.z == 10.0 + 5 * i
                assert decoded.header.frame_id == "world"
            elif channel.topic == "/target/pose":
                assert decoded.pose.position.z == 10.0 + i
                assert decoded.header.frame_id == "world"
            elif channel.topic == "/gaussloc/image_marker":
                assert (decoded.type, decoded.action, decoded.ns, decoded.filled) == (3, 0, "gaussloc", 0)
                assert decoded.header.frame_id == "camera_optical"
                assert decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec == stamp
                assert (decoded.position.x, decoded.position.y) == (20.5 + i, 24.5)
                assert len(decoded.points) == 72 and decoded.scale == 2.0
                # Each vertex on the ellipse's 1-sigma contour, half a pixel down and right.
                inv = np.linalg.inv(np.array([[16.0, 2.0], [2.0, 9.0]]))
                for p in decoded.points:
                    d = np.array([p.x - 20.5 - i, p.y - 24.5])
                    assert abs(d @ inv @ d - 1.0) < 1e-9
            elif channel.topic == "/gaussloc/detections":
                (d,) = decoded.detections
                assert d.header.frame_id == decoded.header.frame_id == "camera_optical"
                assert d.header.stamp.sec * 10**9 + d.header.stamp.nanosec == stamp
                (h,) = d.results
                assert (h.hypothesis.class_id, h.hypothesis.score) == ("target", 0.9)
                assert (h.pose.pose.position.x, h.pose.pose.position.y) == (20.0 + i, 24.0)
                # The pose's covariance is the centre's (the example's), the box the spread's.
                cov = list(h.pose.covariance)
                assert [cov[0], cov[1], cov[6], cov[7]] == [4.0, 0.5, 0.5, 2.25]
                assert (d.bbox.center.position.x, d.bbox.center.position.y) == (20.0 + i, 24.0)
                # The 1-sigma ellipse's box: twice the semi-axes (the square roots of the
                # covariance's eigenvalues), turned by the major axis' angle.
                w, v = np.linalg.eigh(np.array([[16.0, 2.0], [2.0, 9.0]]))
                assert abs(d.bbox.size_x - 2 * np.sqrt(w[1])) < 1e-12
                assert abs(d.bbox.size_y - 2 * np.sqrt(w[0])) < 1e-12
                major = v[:, 1] if v[0, 1] >= 0 else -v[:, 1]
                assert abs(np.tan(d.bbox.center.theta) - major[1] / major[0]) < 1e-12
            elif channel.topic == "/gaussloc/markers":
                (marker,) = decoded.markers
                assert marker.type == 2 and marker.ns == "gaussloc"
                assert marker.pose.orientation.w == 1.0
            elif channel.topic == "/diagnostics":
                (status,) = decoded.status
                assert (status.level, status.name) == (0, "/gaussloc: pipeline")
                assert status.hardware_id == "camera_optical"
                assert [(kv.key, kv.value) for kv in status.values] == [("frames processed", str(i + 1))]
            elif channel.topic == "/gaussloc/transition_event":
                assert (decoded.transition.id, decoded.transition.label) == (1, "configure")
                assert (decoded.start_state.id, decoded.start_state.label) == (1, "unconfigured")
                assert (decoded.goal_state.id, decoded.goal_state.label) == (10, "configuring")
                assert decoded.timestamp == T0
            elif channel.topic == "/bond":
                assert (decoded.id, decoded.active) == ("gaussloc", True)
                assert decoded.instance_id == "0b5c2f4e-9d3a-4c1e-8f7a-2d6b1e9c4a70"
                assert decoded.heartbeat_timeout == 4.0
                assert abs(decoded.heartbeat_period - 0.1) < 1e-7
            elif channel.topic == "/tf":
                body, mount = decoded.transforms
                assert (body.header.frame_id, body.child_frame_id) == ("world", "chaser")
                assert body.header.stamp.sec * 10**9 + body.header.stamp.nanosec == T0 + i * 100_000_000
                assert (body.transform.translation.x, body.transform.translation.z) == (0.0, -float(i))
                r = body.transform.rotation
                assert (r.x, r.y, r.z, r.w) == (0.0, 0.0, 0.6, 0.8)
                assert (mount.header.frame_id, mount.child_frame_id) == ("chaser", "camera_optical")
                assert mount.transform.translation.x == 0.1 and mount.transform.rotation.w == 1.0
        assert seen == COUNTS


def test_serialized_metadata_is_yaml(recording):
    from ruamel.yaml import YAML

    with recording.open("rb") as f:
        reader = make_reader(f)
        (meta,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    info = YAML(typ="safe").load(meta.metadata["serialized_metadata"])
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["message_count"] == sum(COUNTS.values())
    assert info["files"][0]["path"] == "sample.mcap"
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert {k: v["message_count"] for k, v in topics.items()} == COUNTS
    assert topics["/camera/image_raw"]["topic_metadata"]["offered_qos_profiles"][0]["depth"] == 5
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0 + 1_000_000


def test_mcap_ros2_reader(recording):
    from mcap_ros2.reader import read_ros2_messages

    ellipses = list(read_ros2_messages(str(recording), topics=["/gaussloc/ellipse"]))
    assert len(ellipses) == N
    assert ellipses[3].ros_msg.mean[0] == 23.0


def test_rosbags_anyreader(recording):
    from rosbags.highlevel import AnyReader

    with AnyReader([recording]) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {t: c.msgtype for t, c in conns.items()} == TOPICS
        assert {t: c.msgcount for t, c in conns.items()} == COUNTS
        qos = conns["/camera/image_raw"].ext.offered_qos_profiles
        assert len(qos) == 1
        assert qos[0].depth == 5
        assert qos[0].reliability.name.lower() == "best_effort"
        qos = conns["/gaussloc/ellipsoid"].ext.offered_qos_profiles
        assert qos[0].durability.name.lower() == "transient_local"

        ellipsoids = [reader.deserialize(raw, c.msgtype)
                      for c, _, raw in reader.messages(connections=[conns["/gaussloc/ellipsoid"]])]
        assert [e.num_views for e in ellipsoids] == [1, 6]
        assert ellipsoids[1].pose.position.z == 15.0
        assert ellipsoids[0].header.frame_id == "world"
        assert list(ellipsoids[0].position_covariance)[8] == 0.04
        assert list(ellipsoids[0].orientation_covariance)[8] == 0.25
        poses = [reader.deserialize(raw, c.msgtype)
                 for c, _, raw in reader.messages(connections=[conns["/gaussloc/ellipsoid_pose"]])]
        assert [list(p.pose.covariance) for p in poses] == [POSE_COVARIANCE] * 2
        assert [p.pose.pose.position.z for p in poses] == [10.0, 15.0]

        for c, t, raw in reader.messages(connections=[conns["/camera/camera_info"]]):
            info = reader.deserialize(raw, c.msgtype)
            assert info.distortion_model == "plumb_bob"
            assert list(info.k) == [100.0, 0.0, 31.5, 0.0, 100.0, 23.5, 0.0, 0.0, 1.0]
            assert t == info.header.stamp.sec * 10**9 + info.header.stamp.nanosec + 1_000_000

        images = [reader.deserialize(raw, c.msgtype)
                  for c, _, raw in reader.messages(connections=[conns["/camera/image_raw"]])]
        assert len(images) == N
        assert images[9].data.dtype == np.uint8
        assert images[9].data[0] == 9


def test_schema_definitions_match_rosbags(recording):
    """Every standard type in our concatenated definitions has the same fields as rosbags' own
    Jazzy type, and the gaussloc_msgs types the same fields as the .msg files."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    import make_cdr_fixtures

    from rosbags.typesys import get_types_from_msg

    jazzy = get_typestore(Stores.ROS2_JAZZY)
    reference = make_cdr_fixtures.typestore()
    expected = set(make_cdr_fixtures.instances(reference))
    with AnyReader([recording]) as reader:
        ours = reader.typestore.fielddefs
        assert expected - SERVICE_ONLY <= set(ours), expected - SERVICE_ONLY - set(ours)
        for name in sorted(expected - SERVICE_ONLY):
            theirs = jazzy.fielddefs.get(name) or reference.fielddefs[name]
            assert ours[name][1] == theirs[1], name
    # The types only services carry: their own definition file, as the node's.
    for name in sorted(SERVICE_ONLY):
        pkg, _, short = name.split("/")
        text = (ROOT / "src/msgs/definitions" / f"{pkg}__{short}.msg").read_text()
        (ours_fields,) = [v[1] for k, v in get_types_from_msg(text, name).items() if k == name]
        assert ours_fields == jazzy.fielddefs[name][1], name


@pytest.fixture(scope="module")
def recording_v8(tmp_path_factory) -> Path:
    """The same sample in bag format 8 (QoS policies as numbers: what Humble's rosbag2 reads)."""
    out = tmp_path_factory.mktemp("rec8") / "sample.mcap"
    subprocess.run(
        ["cargo", "run", "--quiet", "--example", "write_sample_recording", "--", str(out), "8"],
        cwd=ROOT, check=True,
    )
    return out


def rosbags_v8_reference(tmp_path, qos):
    """What rosbags' own version-8 MCAP writer makes of one topic offering `qos`: its channel's
    QoS string and its `serialized_metadata`, parsed."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    from ruamel.yaml import YAML

    bag = tmp_path / "rosbags_v8"
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        writer.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=typestore,
                              offered_qos_profiles=qos)
    (mcap_file,) = bag.glob("*.mcap")
    with mcap_file.open("rb") as f:
        reader = make_reader(f)
        (channel,) = reader.get_summary().channels.values()
        (meta,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    return (YAML(typ="safe").load(channel.metadata["offered_qos_profiles"]),
            YAML(typ="safe").load(meta.metadata["serialized_metadata"]))


def test_bag_format_8_matches_rosbags_v8_writer(recording_v8, tmp_path):
    """Format 8 writes QoS policies as rmw's numbers, in the channel and, as a string, in
    `serialized_metadata`: as rosbags' version-8 writer does for the same profile. rosbags
    reads the numbers back as the profile written."""
    from rosbags.highlevel import AnyReader
    from ruamel.yaml import YAML

    with AnyReader([recording_v8]) as reader:
        conns = {c.topic: c for c in reader.connections}
        (images,) = conns["/camera/image_raw"].ext.offered_qos_profiles
        assert images.reliability.name.lower() == "best_effort" and images.depth == 5
        (latched,) = conns["/gaussloc/ellipsoid"].ext.offered_qos_profiles
        assert latched.durability.name.lower() == "transient_local"
        assert latched.reliability.name.lower() == "reliable"
        assert {c.topic: c.msgcount for c in conns.values()} == COUNTS

    with recording_v8.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        by_topic = {c.topic: c for c in reader.get_summary().channels.values()}
        (meta,) = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
    ours_channel = YAML(typ="safe").load(by_topic["/camera/image_raw"].metadata["offered_qos_profiles"])
    ours_meta = YAML(typ="safe").load(meta.metadata["serialized_metadata"])

    theirs_channel, theirs_meta = rosbags_v8_reference(tmp_path, [images])
    assert ours_channel == theirs_channel
    assert ours_channel[0]["reliability"] == 2 and ours_channel[0]["history"] == 1
    assert ours_meta["version"] == theirs_meta["version"] == 8
    # The same keys (rosbags leaves custom_data empty as null, we as {}), the QoS a string
    # holding the same YAML as the channel's.
    assert set(ours_meta) == set(theirs_meta)
    topics = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in ours_meta["topics_with_message_count"]}
    (their_topic,) = [t["topic_metadata"] for t in theirs_meta["topics_with_message_count"]]
    assert set(topics["/camera/image_raw"]) == set(their_topic)
    assert isinstance(their_topic["offered_qos_profiles"], str)
    assert isinstance(topics["/camera/image_raw"]["offered_qos_profiles"], str)
    assert (YAML(typ="safe").load(topics["/camera/image_raw"]["offered_qos_profiles"])
            == YAML(typ="safe").load(their_topic["offered_qos_profiles"]) == ours_channel)
