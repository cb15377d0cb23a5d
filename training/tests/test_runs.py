"""A run carried in the repository: packed small, unpacked where a machine has none, resumed."""

import json

import torch
from test_cascade import run, write_shards

from kinehand_training import runs


def test_a_packed_run_resumes_where_it_stopped_and_ends_near_the_straight_run(tmp_path):
    write_shards(tmp_path / "d", 32)
    run(tmp_path, "straight", "param=30")
    run(tmp_path, "split", "param=30", ["--stop-after", "20"])
    # a step logged after the checkpoint (a run killed between the two) is not carried
    with (tmp_path / "split" / "log.jsonl").open("a") as f:
        f.write(json.dumps({"phase": "param", "step": 25, "loss": 1.0}) + "\n")
    runs.pack(tmp_path / "split", tmp_path / "carried")
    state = json.loads((tmp_path / "carried" / "state.json").read_text())
    assert (state["phase"], state["step"]) == (3, 20)
    packed = torch.load(tmp_path / "carried" / "checkpoint.pt", weights_only=False)
    moments = list(packed["optimizer"]["state"].values())
    assert moments and all("exp_avg" not in m for m in moments)
    assert all(m["exp_avg_sq"].dtype == torch.bfloat16 for m in moments)
    # another machine: no run folder yet
    assert runs.unpack(tmp_path / "carried", tmp_path / "elsewhere")
    assert not runs.unpack(tmp_path / "carried", tmp_path / "elsewhere"), "not behind: kept"
    log = run(tmp_path, "elsewhere", "param=30")
    assert [r["step"] for r in log] == [10, 20, 30], "the log shows the whole run"
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)
    b = torch.load(tmp_path / "elsewhere" / "checkpoint.pt", weights_only=False)
    assert b["state"]["phase"] == a["state"]["phase"]
    moved = max(float((a["model"][k] - b["model"][k]).abs().max()) for k in a["model"])
    # ten steps of at most lr each apart (the first moment restarted), never more
    assert 0.0 < moved < 10 * 1e-3 * 1.5, moved
