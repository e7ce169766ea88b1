"""The job scripts' shared recipe (training/jobs/recipe.sh) is valid for the trainer and
describes the network that models/gaussloc.onnx actually is."""

import re
import shlex
import subprocess
from pathlib import Path

import onnx

from gaussloc_train import train

ROOT = Path(__file__).resolve().parents[2]


def recipe_array(name: str) -> list[str]:
    out = subprocess.run(
        ["bash", "-c", f'source training/jobs/recipe.sh && printf "%s\\n" "${{{name}[@]}}"'],
        cwd=ROOT, check=True, capture_output=True, text=True,
    ).stdout
    return out.splitlines()


def parse(*arrays: str):
    argv = ["--data", "d", "--out", "o"]
    for a in arrays:
        argv += recipe_array(a)
    return train.build_parser().parse_args(argv)


def test_recipe_parses_for_every_stage():
    first = parse("NET_ARGS", "STAGE1_ARGS")
    later = parse("NET_ARGS", "STAGE_ARGS")
    assert first.lr == 2e-3 and first.seed == 0
    assert first.batch_size == later.batch_size and first.lambda_js == later.lambda_js


def last_stage() -> list[str]:
    """The last line of bundled.sh's STAGES, split into words ("run epochs lr seed loss
    [train.py options]"): the stage whose export is the bundled model."""
    text = (ROOT / "training/jobs/bundled.sh").read_text()
    block = re.search(r'STAGES="\$\{STAGES-(.*?)\}"', text, re.S).group(1)
    return shlex.split([l for l in block.splitlines() if l.strip()][-1])


def test_recipe_is_the_bundled_network():
    meta = {p.key: p.value for p in onnx.load(str(ROOT / "models/gaussloc.onnx"), load_external_data=False).metadata_props}
    argv = ["--data", "d", "--out", "o"] + recipe_array("NET_ARGS") + recipe_array("STAGE_ARGS")
    stage = last_stage()
    args = train.build_parser().parse_args(argv + stage[5:])
    assert (stage[3], stage[4]) == (meta["gaussloc.seed"], meta["gaussloc.loss"])
    assert args.encoder == meta["gaussloc.encoder"]
    assert args.decoder_channels == meta["gaussloc.decoder_channels"]
    assert args.net_size == f'{meta["gaussloc.input_width"]}x{meta["gaussloc.input_height"]}'
    assert args.resize == meta["gaussloc.resize"]


def test_the_bundled_model_carries_the_calibration_the_recipe_fits():
    meta = {p.key: p.value for p in onnx.load(str(ROOT / "models/gaussloc.onnx"), load_external_data=False).metadata_props}
    from gaussloc_train.calibration import KEY, check
    c = check(meta[KEY])
    assert "validation split" in c["fitted_on"]
    text = (ROOT / "training/jobs/bundled.sh").read_text()
    assert "gaussloc calibrate --data \"$DATA\" --split validation" in text
    assert "gaussloc_train.calibration --model models/gaussloc.onnx" in text
    # The centre's uncertainty, fitted by the same step.
    from gaussloc_train.calibration import CENTRE_KEY, check_centre
    u = check_centre(meta[CENTRE_KEY])
    assert "validation split" in u["fitted_on"] and 0 < u["scale"] < 1
    assert "--centre-out \"$RUN/centre_uncertainty.json\"" in text
    assert "--centre-uncertainty \"$RUN/centre_uncertainty.json\"" in text
