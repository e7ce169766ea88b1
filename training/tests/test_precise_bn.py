"""precise_bn: BatchNorm running statistics become the average of the batch statistics over
the training images, weights untouched, and the result still exports."""

import pytest
import torch

from gaussloc_train import export, precise_bn
from gaussloc_train.data import GaussDataset
from gaussloc_train.tiny import make_tiny_model
from gaussloc_train.train import load_checkpoint_model, make_loader, parse_size


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pbn")
    make_tiny_model(out, epochs=1)
    return out


def test_statistics_are_the_average_of_the_batch_statistics(tiny_run):
    model, ckpt = load_checkpoint_model(tiny_run / "run" / "best.pt")
    cfg = ckpt["args"]
    ds = GaussDataset(tiny_run / "data", "train", parse_size(cfg["net_size"]), cfg["resize"])
    loader = make_loader(ds, 4, 0)
    weights = {k: v.clone() for k, v in model.named_parameters()}
    first = precise_bn.batchnorms(model)[0]
    momentum = first.momentum
    first.running_mean.fill_(123.0)  # stale statistics must not survive

    inputs = []
    hook = first.register_forward_pre_hook(lambda m, args: inputs.append(args[0].detach().clone()))
    batches = precise_bn.precise_bn(model, loader)
    hook.remove()

    assert batches == len(inputs) == 2  # 8 training images in batches of 4
    mean = torch.stack([x.mean(dim=(0, 2, 3)) for x in inputs]).mean(0)
    var = torch.stack([x.var(dim=(0, 2, 3), unbiased=True) for x in inputs]).mean(0)
    torch.testing.assert_close(first.running_mean, mean, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(first.running_var, var, rtol=1e-5, atol=1e-6)
    assert first.momentum == momentum and not model.training
    for k, v in model.named_parameters():
        assert torch.equal(v, weights[k]), k

    # The same images give the same statistics, whatever the statistics were before.
    before = first.running_var.clone()
    first.running_var.fill_(7.0)
    precise_bn.precise_bn(model, loader)
    assert torch.equal(first.running_var, before)


def test_cli_writes_a_checkpoint_that_exports(tiny_run, tmp_path):
    out = precise_bn.main(["--checkpoint", str(tiny_run / "run" / "best.pt"), "--data", str(tiny_run / "data"),
                           "--images", "8", "--batch-size", "4", "--threads", "1",
                           "--out", str(tmp_path / "pbn.pt")])
    ckpt = torch.load(out, map_location="cpu", weights_only=False)
    assert ckpt["precise_bn"]["batches"] == 2 and ckpt["precise_bn"]["images"] == 8
    export.export(out, tmp_path / "pbn.onnx")
    with pytest.raises(SystemExit, match="no such checkpoint"):
        precise_bn.main(["--checkpoint", str(tmp_path / "missing.pt"), "--data", str(tiny_run / "data"),
                         "--out", str(tmp_path / "x.pt")])


def test_bad_inputs_are_clear_errors(tiny_run, tmp_path):
    with pytest.raises(ValueError, match="no BatchNorm"):
        precise_bn.precise_bn(torch.nn.Sequential(torch.nn.Conv2d(1, 1, 3)), [])
    model, _ = load_checkpoint_model(tiny_run / "run" / "best.pt")
    with pytest.raises(ValueError, match="no training images"):
        precise_bn.precise_bn(model, [])
    with pytest.raises(SystemExit, match="--images must be"):
        precise_bn.main(["--checkpoint", str(tiny_run / "run" / "best.pt"), "--data", str(tiny_run / "data"),
                         "--images", "0", "--out", str(tmp_path / "x.pt")])
