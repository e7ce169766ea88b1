"""The node seen from another DDS implementation: Eclipse Cyclone DDS (the Python binding), the
middleware under `rmw_cyclonedds_cpp`, publishes `sensor_msgs/Image`s on `rt/camera/image_raw`
and reads `gaussloc_msgs/GaussianEllipse` from `rt/gaussloc/ellipse` — the DDS topics and type
names `ros2 topic pub` / `ros2 topic echo` use. This checks the wire types, the ROS 2 name
mangling and QoS matching with a peer that shares no code with ros2-client/RustDDS.

DDS traffic must stay in a private network namespace: run by `scripts/test-dds.sh` (skipped
unless GAUSSLOC_DDS_TESTS=1). The node binary is GAUSSLOC_BIN (default: target/debug/gaussloc).
"""

import math
import os
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

if os.environ.get("GAUSSLOC_DDS_TESTS") != "1":
    pytest.skip("needs a private network namespace: run scripts/test-dds.sh", allow_module_level=True)

cyclonedds = pytest.importorskip("cyclonedds")
import cyclonedds.idl.annotations as annotate  # noqa: E402
from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import array, float64, int32, sequence, uint8, uint32  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
DOMAIN = 89


@dataclass
@annotate.final
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
@annotate.final
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
@annotate.final
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
@annotate.final
class GaussianEllipse(IdlStruct, typename="gaussloc_msgs::msg::dds_::GaussianEllipse_"):
    header: Header
    mean: array[float64, 2]
    covariance: array[float64, 4]
    semi_major: float64
    semi_minor: float64
    angle: float64
    confidence: float64
    truncated: bool
    image_width: uint32
    image_height: uint32


@dataclass
@annotate.final
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str
    value: str


@dataclass
@annotate.final
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: uint8  # `byte`: an octet
    name: str
    message: str
    hardware_id: str
    values: sequence[KeyValue]


@dataclass
@annotate.final
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header
    status: sequence[DiagnosticStatus]


def ellipse_image(k: int, w: int, h: int, cx: float, cy: float) -> Image:
    """A bright (230) filled ellipse, semi-axes 30 × 18 px, on a dark (20) background."""
    data = bytearray(w * h)
    for y in range(h):
        for x in range(w):
            u, v = (x - cx) / 30.0, (y - cy) / 18.0
            data[y * w + x] = 230 if u * u + v * v <= 1.0 else 20
    return Image(
        header=Header(stamp=Time(sec=1000 + k, nanosec=500), frame_id="camera_optical_frame"),
        height=h, width=w, encoding="mono8", is_bigendian=0, step=w, data=list(data),
    )


def node_binary() -> Path:
    return Path(os.environ.get("GAUSSLOC_BIN", ROOT / "target/debug/gaussloc"))


@pytest.fixture()
def node():
    binary = node_binary()
    if not binary.exists():
        # (scripts/test.sh, the whole suite, sets GAUSSLOC_NO_SKIP: there it is a failure.)
        if os.environ.get("GAUSSLOC_NO_SKIP"):
            pytest.fail(f"{binary} not built")
        pytest.skip(f"{binary} not built")
    model = ROOT / "tests/fixtures/models/gray_letterbox.onnx"
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_LOCALHOST_ONLY="1", RUST_LOG="info,rustdds=warn")
    proc = subprocess.Popen(
        [str(binary), "node", "--ros-args", "-p", f"model_path:={model}", "-p", "threads:=1",
         "-r", "__node:=gaussloc_cyclone_test"],
        env=env,
    )
    yield proc
    proc.send_signal(signal.SIGINT)
    try:
        assert proc.wait(timeout=15) == 0, "the node did not exit cleanly on SIGINT"
    finally:
        if proc.poll() is None:
            proc.kill()


def loopback_only(monkeypatch):
    """Cyclone DDS on loopback only, unicast to the node, as verified with RustDDS in
    ../shared/reference/ros2-mcap.md §1.10."""
    monkeypatch.setenv(
        "CYCLONEDDS_URI",
        "<CycloneDDS><Domain><General><Interfaces><NetworkInterface address=\"127.0.0.1\" multicast=\"false\"/>"
        "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
        "<ParticipantIndex>auto</ParticipantIndex><Peers><Peer address=\"127.0.0.1\"/></Peers>"
        "</Discovery></Domain></CycloneDDS>",
    )


def test_cyclone_peer_gets_ellipses_with_the_image_stamps(node, monkeypatch):
    loopback_only(monkeypatch)
    dp = DomainParticipant(DOMAIN)
    reliable = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(10),
                   Policy.DataRepresentation(use_cdrv0_representation=True))
    images = DataWriter(dp, Topic(dp, "rt/camera/image_raw", Image), qos=reliable)
    ellipses = DataReader(dp, Topic(dp, "rt/gaussloc/ellipse", GaussianEllipse), qos=reliable)
    diagnostics = DataReader(dp, Topic(dp, "rt/diagnostics", DiagnosticArray), qos=reliable)

    w, h = 160, 100
    centres = [(60.0, 40.0), (100.0, 55.0), (80.0, 70.0)]
    received = {}
    deadline = time.time() + 90
    for k, (cx, cy) in enumerate(centres):
        frame = ellipse_image(k, w, h, cx, cy)
        while k not in received:
            assert time.time() < deadline, f"no ellipse for frame {k}; got {sorted(received)}"
            assert node.poll() is None, "the node exited"
            images.write(frame)
            t_send = time.time()
            while time.time() - t_send < 1.0 and k not in received:
                for e in ellipses.take(N=10):
                    received[e.header.stamp.sec - 1000] = e
                time.sleep(0.02)

    for k, (cx, cy) in enumerate(centres):
        e = received[k]
        # The header is the image's, unchanged (never now()).
        assert (e.header.stamp.sec, e.header.stamp.nanosec) == (1000 + k, 500)
        assert e.header.frame_id == "camera_optical_frame"
        assert (e.image_width, e.image_height) == (w, h)
        # The fixture model is a box filter of the image: its Gaussian sits on the bright ellipse.
        assert math.hypot(e.mean[0] - cx, e.mean[1] - cy) < 3.0, (k, e.mean, (cx, cy))
        assert e.covariance[1] == e.covariance[2]
        assert e.semi_major >= e.semi_minor > 0
        assert not e.truncated

    # The node's health on /diagnostics, as rqt_robot_monitor or the aggregator would read it:
    # the pipeline's status is OK once the frames are processed (a report every second). The
    # reader may still hold reports published before the last frame was processed (a CI run once
    # read one that counted 2 of the 3 frames), so wait for the first report that counts them all.
    def counted(status):
        return int({kv.key: kv.value for kv in status.values}["frames processed"])

    # Each status is judged as it is read: a batch may hold a good report and, after it, one
    # from after the image timeout (WARN from then on).
    pipeline, last = None, None
    deadline = time.time() + 30
    while pipeline is None:
        assert time.time() < deadline, (
            f"no OK pipeline status counting {len(centres)} frames on /diagnostics; last {last}"
        )
        for report in diagnostics.take(N=10):
            for status in report.status:
                if status.name == "/gaussloc_cyclone_test: pipeline":
                    last = status
                    if pipeline is None and status.level == 0 and counted(status) >= len(centres):
                        pipeline = status
        time.sleep(0.05)
    values = {kv.key: kv.value for kv in pipeline.values}
    assert counted(pipeline) >= len(centres), values
    assert values["frames failed"] == "0"
    assert pipeline.hardware_id == "camera_optical_frame"


def test_node_names_cyclone_readers_it_cannot_serve(node, monkeypatch):
    """Readers that ask for a deadline or for manual liveliness match none of the node's
    writers (which offer neither): Cyclone connects nothing and says nothing, the node names
    both in /diagnostics, with the periods as Cyclone announces them. (A manual liveliness kind
    without a lease, which RustDDS would match, Cyclone refuses too.)"""
    loopback_only(monkeypatch)
    dp = DomainParticipant(DOMAIN)
    reliable = [Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(10),
                Policy.DataRepresentation(use_cdrv0_representation=True)]
    ellipse_topic = Topic(dp, "rt/gaussloc/ellipse", GaussianEllipse)
    _deadline = DataReader(dp, ellipse_topic,
                           qos=Qos(*reliable, Policy.Deadline(duration(milliseconds=250))))
    _manual = DataReader(dp, ellipse_topic,
                         qos=Qos(*reliable, Policy.Liveliness.ManualByTopic(duration(seconds=2))))
    _kind_only = DataReader(dp, ellipse_topic,
                            qos=Qos(*reliable, Policy.Liveliness.ManualByTopic(duration(infinite=True))))
    diagnostics = DataReader(dp, Topic(dp, "rt/diagnostics", DiagnosticArray), qos=Qos(*reliable))

    wanted = [
        "a subscription on /gaussloc/ellipse requests a deadline of 0.25 s, this node offers no deadline",
        "a subscription on /gaussloc/ellipse requests liveliness manual_by_topic with a lease of 2 s",
        "a subscription on /gaussloc/ellipse requests liveliness manual_by_topic, this node "
        "offers automatic liveliness with no lease: under Fast DDS or Cyclone DDS it receives nothing",
    ]
    last = None
    deadline = time.time() + 60
    while True:
        assert time.time() < deadline, f"the readers were not named on /diagnostics; last {last}"
        assert node.poll() is None, "the node exited"
        for report in diagnostics.take(N=10):
            for status in report.status:
                if status.name == "/gaussloc_cyclone_test: pipeline":
                    last = {kv.key: kv.value for kv in status.values}.get("endpoints that cannot connect")
        if last is not None and all(w in last for w in wanted):
            break
        time.sleep(0.1)
