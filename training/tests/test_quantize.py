"""The int8 export (kinehand_training/quantize.py): the eager cascade rebuilt from an export's
frozen constants, then its hidden fully connected layers in int8 with calibrated scales."""

import json

import pytest
import torch
from test_cascade import run, write_shards

from kinehand_training import quantize, shards


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("q")
    write_shards(tmp / "d", 32)
    run(
        tmp,
        "run",
        "box=5,rot=5,scale=5,param=5",
        ["--stages", "box,rot,scale", "--net", "pcnn", "--aux-net", "pcnn"],
    )
    return tmp


def test_the_cascade_rebuilt_from_an_export_gives_its_outputs_exactly(trained):
    model, manifest = quantize.rebuild(trained / "run")
    scripted = torch.jit.load(str(trained / "run" / "cascade.pt"))
    x = shards.load(trained / "d").images.float()[:6]
    with torch.no_grad():
        for a, b in zip(model(x), scripted(x), strict=True):
            assert torch.equal(a, b)
    assert manifest["variant"]["stages"] == ["box", "rot", "scale"]


def test_a_manifest_that_does_not_match_the_module_is_refused(trained, tmp_path):
    for f in ("cascade.pt", "manifest.json"):
        (tmp_path / f).write_bytes((trained / "run" / f).read_bytes())
    m = json.loads((tmp_path / "manifest.json").read_text())
    m["arch"]["param_pcnn"] = "1|8k3/2,16/2,32/2|64"
    (tmp_path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ValueError):
        quantize.rebuild(tmp_path)


def test_the_int8_export_runs_int8_layers_and_gives_a_frame_one_answer_at_any_batch(trained):
    out = trained / "int8"
    quantize.main([str(trained / "run"), "--calib", str(trained / "d"), "--out", str(out)])
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["export"]["quantized"]["calibration"]["frames"] == 32
    assert manifest["export"]["eager_vs_exported_max_abs"] == 0.0
    assert manifest["entry"] == "stages"
    q = torch.jit.load(str(out / "cascade.pt"))
    graphs = "".join(str(getattr(q, f"{n}_stage").graph) for n in quantize.NETS)
    assert graphs.count("quantized::linear_relu") == 8, "two int8 layers per network"
    x = shards.load(trained / "d").images.float()[:8]
    with torch.no_grad():
        batched = q(x)
        for i in range(8):
            alone = q(x[i : i + 1])
            for a, b in zip(batched, alone, strict=True):
                assert (a[i] - b[0]).abs().max() < 1e-4


def test_a_param_net_trained_from_an_export_keeps_its_box_rot_and_scale_nets(trained):
    from kinehand_training import from_export

    from_export.main([str(trained / "run"), "--out", str(trained / "from")])
    run(
        trained,
        "param-only",
        "param=5",
        [
            "--stages",
            "box,rot,scale",
            "--net",
            "pcnn",
            "--aux-net",
            "pcnn",
            "--from",
            str(trained / "from"),
        ],
    )
    mine = torch.load(trained / "param-only" / "checkpoint.pt", weights_only=False)
    theirs, _ = quantize.rebuild(trained / "run")
    for k, v in theirs.state_dict().items():
        if k.split(".")[0] in ("box", "rot", "scale"):
            assert torch.equal(mine["model"][k], v), k
    assert mine["mean_bone_sum"] == pytest.approx(
        json.loads((trained / "run" / "manifest.json").read_text())["mean_bone_sum_mm"]
    )
