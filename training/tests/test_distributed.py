"""Training past one process: two CPU processes under torchrun (DDP, gloo) take a step as one
process does at the same global batch, and their checkpoint says so."""

import os
import subprocess
import sys

import torch
from test_cascade import write_shards

from kinehand_training import train

ARGS = [
    "--stages", "none", "--steps", "param=6", "--lr", "1e-3", "--batch", "8",
    "--threads", "1", "--precision", "fp32", "--log-every", "2", "--checkpoint-every", "100",
]  # fmt: skip


def test_two_processes_end_where_one_process_ends_at_the_same_global_batch(tmp_path):
    write_shards(tmp_path / "d", 32)
    train.main(["--data", str(tmp_path / "d"), "--out", str(tmp_path / "one"), *ARGS])
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    cmd += ["-m", "kinehand_training.train", "--data", str(tmp_path / "d")]
    cmd += ["--out", str(tmp_path / "two"), *ARGS]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    one = torch.load(tmp_path / "one" / "checkpoint.pt", weights_only=False)
    two = torch.load(tmp_path / "two" / "checkpoint.pt", weights_only=False)
    assert (two["state"]["phase"], two["state"]["step"]) == (one["state"]["phase"], 0)
    loss_one, loss_two = one["state"]["final_loss"]["param"], two["state"]["final_loss"]["param"]
    assert abs(loss_two - loss_one) < 1e-4 * loss_one, (loss_one, loss_two)
    moved = 0
    init = train.cascade_of(one["args"], torch.zeros(30)).state_dict()
    for k, v in one["model"].items():
        assert torch.allclose(v, two["model"][k], atol=2e-5, rtol=1e-4), k
        if k.startswith("param.") and not torch.equal(v, init[k]):
            moved += 1
    assert moved > 0, "the ParamNet did not train"
    # the lead process alone wrote the log, with the whole batch's loss
    log_one = (tmp_path / "one" / "log.jsonl").read_text().splitlines()
    log_two = (tmp_path / "two" / "log.jsonl").read_text().splitlines()
    assert len(log_two) == len(log_one) == 3
