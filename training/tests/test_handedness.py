"""The handedness classifier (kinehand_training/handedness.py): a mirrored hand's window is the
right hand's with its rows reversed, the logit is antisymmetric under that flip, and a short run
trains, exports and names the classifier in the cascade's manifest."""

import json

import torch
from test_cascade import run, write_shards

from kinehand_training import geometry as g
from kinehand_training import handedness as h
from kinehand_training import shards


def test_a_mirrored_hand_s_window_is_the_window_with_its_rows_reversed(tmp_path):
    write_shards(tmp_path / "d", 6)
    data = shards.load(tmp_path / "d")
    half = g.pool_depth(data.images.float().unsqueeze(1), 2)
    w = h.windows(half, data.joints, 900.0, None)
    hm, jm = h.mirror(half, data.joints)
    wm = h.windows(hm, jm, 900.0, None)
    assert (w < 1.0).any()  # the windows hold the hand
    assert torch.allclose(wm, w.flip(-2), atol=1e-5)
    assert not torch.allclose(wm, w, atol=1e-2)


def test_the_logit_of_the_flipped_window_is_minus_the_logit():
    torch.manual_seed(0)
    model = h.Handedness().eval()
    w = torch.rand(5, 1, h.WINDOW_PX, h.WINDOW_PX) * 2.0 - 1.0
    with torch.no_grad():
        z, zf = model(w), model(w.flip(-2))
    assert z.shape == (5,)
    assert torch.equal(zf, -z)


def test_a_short_run_exports_the_classifier_beside_the_cascade(tmp_path):
    write_shards(tmp_path / "d", 32)
    run(tmp_path, "m", "param=5")
    model_dir = tmp_path / "m"
    h.main(
        [
            "--data",
            str(tmp_path / "d"),
            "--model",
            str(model_dir),
            "--steps",
            "4",
            "--batch",
            "8",
            "--log-every",
            "2",
            "--eval",
            str(tmp_path / "d"),
        ]
    )
    manifest = json.loads((model_dir / "manifest.json").read_text())
    assert manifest["handedness"] == {"file": h.FILE, "window_px": h.WINDOW_PX}
    report = json.loads((model_dir / h.REPORT).read_text())
    assert report["training"]["steps"] == 4
    assert len(report["training"]["log"]) == 2
    acc = report["eval"][str(tmp_path / "d")]
    assert acc["frames"] == 32
    assert 0.0 <= acc["right_as_right"] <= 1.0 and 0.0 <= acc["left_as_left"] <= 1.0
    scripted = torch.jit.load(str(model_dir / h.FILE))
    w = torch.rand(3, 1, h.WINDOW_PX, h.WINDOW_PX) * 2.0 - 1.0
    assert torch.equal(scripted(w.flip(-2)), -scripted(w))
