"""The committed golden CDR fixtures are what rosbags produces from our .msg files today."""

import importlib.util
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
spec = importlib.util.spec_from_file_location("make_cdr_fixtures", HERE / "make_cdr_fixtures.py")
make_cdr_fixtures = importlib.util.module_from_spec(spec)
spec.loader.exec_module(make_cdr_fixtures)


@pytest.fixture(scope="module")
def expected():
    return make_cdr_fixtures.fixtures()


def test_fixtures_are_up_to_date(expected):
    stale = [p.name for p, data in expected.items() if not p.exists() or p.read_bytes() != data]
    assert not stale, f"run tests/python/make_cdr_fixtures.py; stale: {stale}"


def test_no_extra_fixtures(expected):
    on_disk = {p.name for p in make_cdr_fixtures.FIXTURE_DIR.glob("*.cdr")}
    assert on_disk == {p.name for p in expected}


def test_fixtures_decode_with_mcap_ros2(expected):
    """A second independent codec (mcap_ros2) decodes the rosbags bytes to the same values."""
    from mcap_ros2._dynamic import generate_dynamic

    ts = make_cdr_fixtures.typestore()
    for type_name in ["gaussloc_msgs/msg/GaussianEllipse", "gaussloc_msgs/msg/EllipsoidEstimate",
                      "sensor_msgs/msg/CameraInfo", "visualization_msgs/msg/MarkerArray"]:
        text, _ = ts.generate_msgdef(type_name, ros_version=2)
        decoders = generate_dynamic(type_name, text)
        decoded = decoders[type_name](make_cdr_fixtures.fixture_path(type_name).read_bytes())
        assert decoded is not None
    ellipse = generate_dynamic(
        "gaussloc_msgs/msg/GaussianEllipse",
        ts.generate_msgdef("gaussloc_msgs/msg/GaussianEllipse", ros_version=2)[0],
    )["gaussloc_msgs/msg/GaussianEllipse"](
        make_cdr_fixtures.fixture_path("gaussloc_msgs/msg/GaussianEllipse").read_bytes()
    )
    assert list(ellipse.mean) == [320.25, 240.5]
    assert ellipse.truncated is True
    assert (ellipse.image_width, ellipse.image_height) == (640, 480)
