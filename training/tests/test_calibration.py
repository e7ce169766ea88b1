"""gaussloc_train.calibration: the metadata key is set (once), the rest of the file is kept."""

import json
import shutil
from pathlib import Path

import onnx
import pytest

from gaussloc_train.calibration import CENTRE_KEY, KEY, check, check_centre, embed

# The Rust tests' box-filter model (tests/python/make_test_models.py): a real gaussloc file.
FIXTURE = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "models" / "gray_letterbox.onnx"


def fixture_copy(tmp_path):
    return Path(shutil.copy(FIXTURE, tmp_path / "model.onnx"))

GOOD = {"form": "log_size_anisotropy", "a0": -0.08, "a1": 1.04, "a2": -0.16, "b": 1.22}


def test_embed_sets_the_key_once_and_keeps_the_rest(tmp_path):
    model = fixture_copy(tmp_path)
    before = onnx.load(str(model))
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps(GOOD))
    out = tmp_path / "calibrated.onnx"
    embed(model, cal, out)
    cal.write_text(json.dumps(dict(GOOD, b=1.3)))
    embed(out, cal)  # in place: replaces the value
    after = onnx.load(str(out))
    keys = [p.key for p in after.metadata_props]
    assert keys.count(KEY) == 1
    meta = {p.key: p.value for p in after.metadata_props}
    assert json.loads(meta[KEY])["b"] == 1.3
    old = {p.key: p.value for p in before.metadata_props}
    assert {k: v for k, v in meta.items() if k != KEY} == old
    assert after.graph.SerializeToString() == before.graph.SerializeToString()


@pytest.mark.parametrize("bad, says", [
    ("{", "not JSON"),
    (json.dumps(dict(GOOD, form="polynomial")), "polynomial"),
    (json.dumps(dict(GOOD, b=-1)), "b >= 0"),
    (json.dumps(dict(GOOD, a1=float("nan"))), "a1"),
    (json.dumps(dict(GOOD, extra=1)), "extra"),
    (json.dumps({k: v for k, v in GOOD.items() if k != "a2"}), "a2"),
])
def test_check_refuses_what_the_consumer_would(bad, says):
    with pytest.raises(ValueError, match=says):
        check(bad)


def test_a_refused_file_leaves_the_model_alone(tmp_path):
    model = fixture_copy(tmp_path)
    data = model.read_bytes()
    cal = tmp_path / "cal.json"
    cal.write_text(json.dumps(dict(GOOD, b=-1)))
    with pytest.raises(ValueError):
        embed(model, cal)
    assert model.read_bytes() == data


COEFFICIENTS = {k: GOOD[k] for k in ("a0", "a1", "a2", "b")}
CENTRE = {"form": "scaled_spread", "scale": 0.2, "scale_truncated": 0.37, "floor_px": 1.1,
          "ellipse_calibration": COEFFICIENTS, "fitted_on": "validation"}


def test_embed_writes_the_centre_uncertainty_beside_the_calibration(tmp_path):
    model = fixture_copy(tmp_path)
    cal, centre = tmp_path / "cal.json", tmp_path / "centre.json"
    cal.write_text(json.dumps(GOOD))
    centre.write_text(json.dumps(CENTRE))
    embed(model, cal, centre=centre)
    centre.write_text(json.dumps(dict(CENTRE, scale=0.3)))
    embed(model, centre=centre)  # the centre alone: the calibration stays
    meta = {p.key: p.value for p in onnx.load(str(model)).metadata_props}
    # Fitted on another calibration's ellipses than the model carries: refused, both ways.
    centre.write_text(json.dumps(dict(CENTRE, ellipse_calibration=dict(COEFFICIENTS, b=1.3))))
    with pytest.raises(ValueError, match="fitted with the ellipse calibration"):
        embed(model, centre=centre)
    cal.write_text(json.dumps(dict(GOOD, b=1.3)))
    centre.write_text(json.dumps(CENTRE))
    with pytest.raises(ValueError, match="fitted with the ellipse calibration"):
        embed(model, cal, centre=centre)
    # ... and a new calibration alone beside the centre uncertainty already in the model.
    with pytest.raises(ValueError, match="fitted with the ellipse calibration"):
        embed(model, cal)
    (tmp_path / "bare").mkdir()
    bare = fixture_copy(tmp_path / "bare")  # no calibration: only one of uncalibrated ellipses
    with pytest.raises(ValueError, match="fitted with the ellipse calibration"):
        embed(bare, centre=centre)
    centre.write_text(json.dumps(dict(CENTRE, ellipse_calibration=None)))
    embed(bare, centre=centre)
    assert json.loads(meta[CENTRE_KEY])["scale"] == 0.3
    assert json.loads(meta[KEY]) == GOOD
    keys = [p.key for p in onnx.load(str(model)).metadata_props]
    assert keys.count(CENTRE_KEY) == 1 and keys.count(KEY) == 1
    with pytest.raises(ValueError, match="nothing to write"):
        embed(model)


@pytest.mark.parametrize("bad, says", [
    (json.dumps(dict(CENTRE, form="log_size_anisotropy")), "log_size_anisotropy"),
    (json.dumps(dict(CENTRE, scale=-0.1)), "scale = -0.1"),
    (json.dumps(dict(CENTRE, scale_truncated=0, floor_px=0)), "no covariance"),
    (json.dumps({k: v for k, v in CENTRE.items() if k != "scale_truncated"}), "scale_truncated"),
    (json.dumps(dict(CENTRE, floor_px="1")), "floor_px"),
    (json.dumps(dict(CENTRE, k=1)), "unknown"),
    (json.dumps(dict(CENTRE, scale=1e-100)), "at least"),
    (json.dumps(dict(CENTRE, scale=1000)), "in \\[0, 100"),
    (json.dumps({k: v for k, v in CENTRE.items() if k != "ellipse_calibration"}), "missing field"),
    (json.dumps(dict(CENTRE, ellipse_calibration={"a0": 1})), "exactly"),
    (json.dumps(dict(CENTRE, ellipse_calibration=dict(COEFFICIENTS, a1=-1.0))), "a1 > 0"),
    (json.dumps(dict(CENTRE, ellipse_calibration=dict(COEFFICIENTS, b=-2.0))), "b >= 0"),
    (json.dumps(dict(CENTRE, fitted_on=3)), "fitted_on"),
    ('{"form": "scaled_spread", "scale": 0.2, "scale": 0.3}', "duplicate"),
    (json.dumps(dict(CENTRE, scale=10**400)), "scale must be a finite number"),
])
def test_check_centre_refuses_what_the_consumer_would(bad, says):
    with pytest.raises(ValueError, match=says):
        check_centre(bad)


def test_a_refused_centre_file_leaves_the_model_alone(tmp_path):
    model = fixture_copy(tmp_path)
    data = model.read_bytes()
    cal, centre = tmp_path / "cal.json", tmp_path / "centre.json"
    cal.write_text(json.dumps(GOOD))
    centre.write_text(json.dumps(dict(CENTRE, floor_px=-1)))
    with pytest.raises(ValueError):
        embed(model, cal, centre=centre)  # the good calibration is not written either
    assert model.read_bytes() == data
