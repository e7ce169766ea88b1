"""gaussloc_train.calibration: the metadata key is set (once), the rest of the file is kept."""

import json
import shutil
from pathlib import Path

import onnx
import pytest

from gaussloc_train.calibration import KEY, check, embed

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
