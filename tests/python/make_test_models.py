"""Generate the small ONNX models the Rust tests use (tests/fixtures/models/).

    .venv/bin/python tests/python/make_test_models.py

They follow the model contract of the training package's export (opset 17, IR <= 10,
input ``image`` [1, C, H, W], output ``logits`` [1, 1, H, W], ``gaussloc.*``
metadata_props). The "network" is one 5x5 box-filter convolution with a gain, so the
flat softmax of its output peaks on bright regions: a bright ellipse on a dark
background gives a heatmap centred on it. Deterministic: same bytes every run.
"""

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OUT = Path(__file__).resolve().parents[1] / "fixtures" / "models"
W, H = 64, 48
GAIN = 6.0


def metadata(channels, color, resize, output, mean, std):
    return {
        "gaussloc.format_version": "1",
        "gaussloc.input_name": "image",
        "gaussloc.output_name": "logits",
        "gaussloc.input_width": str(W),
        "gaussloc.input_height": str(H),
        "gaussloc.input_channels": str(channels),
        "gaussloc.color": color,
        "gaussloc.layout": "NCHW",
        "gaussloc.pixel_scale": repr(1.0 / 255.0),
        "gaussloc.mean": ",".join(repr(m) for m in mean),
        "gaussloc.std": ",".join(repr(s) for s in std),
        "gaussloc.resize": resize,
        "gaussloc.output": output,
        "gaussloc.encoder": "box5x5-test",
    }


def model(channels, output="logits", width=W, height=H, out_name="logits"):
    k = np.full((1, channels, 5, 5), GAIN / (25.0 * channels), dtype=np.float32)
    nodes = [helper.make_node("Conv", ["image", "k"], ["conv" if output == "probabilities" else out_name],
                              pads=[2, 2, 2, 2])]
    inits = [numpy_helper.from_array(k, "k")]
    if output == "probabilities":
        inits += [numpy_helper.from_array(np.array([1, -1], dtype=np.int64), "flat"),
                  numpy_helper.from_array(np.array([1, 1, height, width], dtype=np.int64), "shape")]
        nodes += [helper.make_node("Reshape", ["conv", "flat"], ["flatv"]),
                  helper.make_node("Softmax", ["flatv"], ["sm"], axis=1),
                  helper.make_node("Reshape", ["sm", "shape"], [out_name])]
    graph = helper.make_graph(
        nodes, "gaussloc_test",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, channels, height, width])],
        [helper.make_tensor_value_info(out_name, TensorProto.FLOAT, [1, 1, height, width])],
        inits)
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="gaussloc-tests")
    m.ir_version = 8
    onnx.checker.check_model(m)
    return m


def transposed_model():
    """The box filter with its output transposed to [1, 1, W, H], its input and output
    declared with dynamic dims: the load-time graph check cannot see it; the run-time shape
    check must."""
    m = model(1, out_name="conv")
    g = m.graph
    g.node.append(helper.make_node("Transpose", ["conv"], ["logits"], perm=[0, 1, 3, 2]))
    del g.input[:]
    g.input.append(helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 1, "h", "w"]))
    del g.output[:]
    g.output.append(helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, 1, "w", "h"]))
    onnx.checker.check_model(m)
    return m


def save(m, meta, name):
    del m.metadata_props[:]
    for key, value in meta.items():
        m.metadata_props.add(key=key, value=value)
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / name).write_bytes(m.SerializeToString())


def main():
    gray = metadata(1, "gray", "letterbox", "logits", [0.5], [0.25])
    save(model(1), gray, "gray_letterbox.onnx")
    rgb = metadata(3, "rgb", "stretch", "probabilities", [0.485, 0.456, 0.406], [0.229, 0.224, 0.225])
    save(model(3, "probabilities"), rgb, "rgb_stretch_prob.onnx")
    # Refusal cases.
    missing = dict(gray); del missing["gaussloc.mean"]
    save(model(1), missing, "bad_missing_mean.onnx")
    save(model(1), dict(gray, **{"gaussloc.input_width": "80"}), "bad_width.onnx")
    save(model(1), dict(gray, **{"gaussloc.color": "cmyk"}), "bad_color.onnx")
    save(model(1), dict(gray, **{"gaussloc.input_channels": "3", "gaussloc.color": "rgb",
                                 "gaussloc.mean": "0.5,0.5,0.5", "gaussloc.std": "0.25,0.25,0.25"}),
         "bad_channels.onnx")
    save(model(1), dict(gray, **{"gaussloc.output_name": "heatmap"}), "bad_output_name.onnx")
    save(model(1), dict(gray, **{"gaussloc.std": "0"}), "bad_std.onnx")
    save(model(1), dict(gray, **{"gaussloc.format_version": "2"}), "bad_version.onnx")
    save(transposed_model(), gray, "bad_transposed_output.onnx")
    # The ellipse calibration (src/calibration.rs): b = 1.5 makes the ellipses more elongated.
    calibration = '{"form": "log_size_anisotropy", "a0": 0.1, "a1": 1.0, "a2": 0.0, "b": 1.5}'
    # With the centre's uncertainty C = k² Σ + f² I (k = 0.2, 0.4 truncated; f = 0.5 px of the grid).
    # Fitted on the ellipses of that calibration, which it records.
    centre = ('{"form": "scaled_spread", "scale": 0.2, "scale_truncated": 0.4, "floor_px": 0.5, '
              '"ellipse_calibration": {"a0": 0.1, "a1": 1.0, "a2": 0.0, "b": 1.5}}')
    save(model(1), dict(gray, **{"gaussloc.ellipse_calibration": calibration,
                                 "gaussloc.centre_uncertainty": centre}),
         "gray_letterbox_calibrated.onnx")
    # A centre uncertainty of another calibration's ellipses than the model's: refused.
    save(model(1), dict(gray, **{"gaussloc.ellipse_calibration": calibration,
                                 "gaussloc.centre_uncertainty": centre.replace('"b": 1.5', '"b": 1.25')}),
         "bad_centre_calibration.onnx")
    save(model(1), dict(gray, **{"gaussloc.ellipse_calibration": calibration.replace("1.5", "-1")}),
         "bad_calibration.onnx")
    save(model(1), dict(gray, **{"gaussloc.centre_uncertainty": centre.replace("0.2,", "-0.2,")}),
         "bad_centre_uncertainty.onnx")


if __name__ == "__main__":
    main()
