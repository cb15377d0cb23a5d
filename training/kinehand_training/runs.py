"""A training run too long for one sitting, carried in the repository (`training/runs/NAME/`).

    python -m kinehand_training.runs pack RUN_DIR training/runs/NAME
    python -m kinehand_training.runs unpack training/runs/NAME RUN_DIR

`pack` writes RUN_DIR's checkpoint in a compact form beside its log and the command that
continues it, at most `LIMIT_MB` in all (a run's checkpoint with Adam's two moments in
float32 is three times its weights): the weights stay float32, Adam's second moment is kept in
bfloat16 and its first moment is dropped (it restarts from zero, and with β₁ = 0.9 it is
rebuilt within a few dozen steps; the second moment, β₂ = 0.999, would take thousands).
`unpack` turns it back into a checkpoint that `train.py` resumes from, unless RUN_DIR's own
checkpoint is as far or further. A resumed run's batches are the same as an uninterrupted
run's; its weights differ from it only by that restart of the first moment.
"""

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

import torch

LIMIT_MB = 20.0
COMPACT = "kinehand-compact-checkpoint"


def position(ck: dict) -> tuple[int, int]:
    return int(ck["state"]["phase"]), int(ck["state"]["step"])


def pack(run: Path, dest: Path) -> None:
    ck = torch.load(run / "checkpoint.pt", weights_only=False, map_location="cpu")
    if ck.get(COMPACT):
        raise SystemExit(f"{run}/checkpoint.pt is already compact")
    opt = ck.get("optimizer")
    if opt is not None:
        for state in opt["state"].values():
            state.pop("exp_avg", None)
            if "exp_avg_sq" in state:
                state["exp_avg_sq"] = state["exp_avg_sq"].to(torch.bfloat16)
    ck["model"] = {k: v.contiguous() for k, v in ck["model"].items()}
    ck[COMPACT] = 1
    dest.mkdir(parents=True, exist_ok=True)
    tmp = dest / "checkpoint.pt.tmp"
    torch.save(ck, tmp)
    os.replace(tmp, dest / "checkpoint.pt")
    phase, step = position(ck)
    # the log up to the checkpoint: the steps logged after it are trained again on resume
    from .train import PHASES

    kept = [
        line
        for line in (run / "log.jsonl").read_text().splitlines()
        if (PHASES.index(json.loads(line)["phase"]), json.loads(line)["step"]) <= (phase, step)
    ]
    (dest / "log.jsonl").write_text("".join(x + "\n" for x in kept))
    (dest / "state.json").write_text(
        json.dumps({"phase": phase, "step": step, "args": ck["args"]}, indent=1, default=str) + "\n"
    )
    size = sum(p.stat().st_size for p in dest.iterdir()) / 1e6
    if size > LIMIT_MB:
        raise SystemExit(f"{dest} holds {size:.1f} MB, more than {LIMIT_MB} MB")
    print(f"packed {run} at phase {phase} step {step} into {dest} ({size:.1f} MB)")


def unpack(src: Path, run: Path) -> bool:
    """Seeds RUN_DIR from the packed run; False when RUN_DIR is already as far."""
    ck = torch.load(src / "checkpoint.pt", weights_only=False, map_location="cpu")
    mine = run / "checkpoint.pt"
    if mine.exists():
        theirs = torch.load(mine, weights_only=False, map_location="cpu")
        if position(theirs) >= position(ck):
            print(f"{run} is at {position(theirs)}, not behind {src} at {position(ck)}")
            return False
    opt = ck.get("optimizer")
    if opt is not None:
        for state in opt["state"].values():
            sq = state["exp_avg_sq"].float()
            state["exp_avg_sq"] = sq
            state["exp_avg"] = torch.zeros_like(sq)
    del ck[COMPACT]
    run.mkdir(parents=True, exist_ok=True)
    torch.save(ck, run / "checkpoint.tmp")
    os.replace(run / "checkpoint.tmp", mine)
    shutil.copyfile(src / "log.jsonl", run / "log.jsonl")
    print(f"unpacked {src} at phase {position(ck)[0]} step {position(ck)[1]} into {run}")
    return True


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    a = sub.add_parser("pack", help="RUN_DIR -> training/runs/NAME")
    a.add_argument("run", type=Path)
    a.add_argument("dest", type=Path)
    b = sub.add_parser("unpack", help="training/runs/NAME -> RUN_DIR")
    b.add_argument("src", type=Path)
    b.add_argument("run", type=Path)
    args = p.parse_args(argv)
    if args.command == "pack":
        pack(args.run, args.dest)
    else:
        unpack(args.src, args.run)


if __name__ == "__main__":
    sys.exit(main())
