"""Fresh frames from the renderer: the stream's records, its determinism, and a trainer that
resumes on it with the same batches. Needs the `kinehand` binary (`KINEHAND_BIN`, set by
scripts/test.sh)."""

import os

import pytest
import torch

from kinehand_training import shards, stream, train

if not stream.binary().exists():
    if os.environ.get("KINEHAND_REQUIRE_BINARIES"):
        raise RuntimeError(f"{stream.binary()} is missing (scripts/test.sh builds it)")
    pytest.skip(f"{stream.binary()} is missing: cargo build -p kinehand", allow_module_level=True)


def test_the_stream_gives_pooled_crops_and_the_same_frames_from_any_start():
    a = stream.read_frames("", 100_000, 4, 3, crops=True)
    b = stream.read_frames("", 100_000, 5, 2, crops=False)
    assert list(a["index"]) == [4, 5, 6] and list(a["subject"]) == [
        100_000_004,
        100_000_005,
        100_000_006,
    ]
    for f in ("joints", "params", "half", "quarter"):
        assert (a[f][1:] == b[f]).all(), f
    # the renderer pools exactly as the trainer and the cascade pool a crop
    half, quarter = shards.pooled(torch.from_numpy(a["crop"].copy()))
    assert torch.equal(half.float().squeeze(1), torch.from_numpy(a["half"]).half().float())
    assert torch.equal(quarter.float().squeeze(1), torch.from_numpy(a["quarter"]).half().float())
    assert (a["half"] < 1.0).any() and (a["joints"][:, 3, 2] != 0).all()


def test_a_bad_option_is_a_clear_error():
    with pytest.raises(RuntimeError, match="max-tilt"):
        stream.read_frames("--max-tilt-deg 120", 100_000, 0, 1)


def run(tmp_path, out: str, extra: list[str] | None = None) -> list[dict]:
    train.main(
        ["--data", "stream:", "--out", str(tmp_path / out), "--stages", "none"]
        + ["--steps", "param=12", "--batch", "8", "--lr", "1e-3", "--threads", "1"]
        + ["--stream-block", "16", "--stream-stats", "32", "--precision", "fp32"]
        + ["--log-every", "4", "--checkpoint-every", "100", *(extra or [])]
    )
    return torch.load(tmp_path / out / "checkpoint.pt", weights_only=False)


def test_a_run_on_the_stream_resumes_with_the_same_batches(tmp_path):
    straight = run(tmp_path, "straight")
    run(tmp_path, "split", ["--stop-after", "7"])
    split = run(tmp_path, "split")
    for k in straight["model"]:
        assert torch.equal(straight["model"][k], split["model"][k]), k
    import json

    m = json.loads((tmp_path / "straight" / "manifest.json").read_text())["training"]
    # 12 steps of 8 from blocks of 16 seen twice: 3 blocks
    assert m["frames"] == 48 and m["data_manifest"]["phases"]["param"]["base_seed"] == 1_600_000
