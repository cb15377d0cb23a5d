"""A handedness classifier for the service's side estimate (docs/DESIGN.md §5, "Two hands"),
trained on the synthetic right hands and their mirror images, and its TorchScript export.

    python -m kinehand_training.handedness --data DIR --out MODEL_DIR [--steps 4000]
        [--batch 64] [--lr 2e-3] [--seed 0] [--threads 1] [--eval DIR ...]

Why a classifier: the service used to run the cascade on a new hand's crop both as it is and
mirrored and keep the run whose joints agree better with the depth. The right-hand model fits a
mirrored (left) hand almost as well as the real one from the depth alone, so that vote was right
on about three frames in four, and on a moving hand the frames' errors are not independent: a
right hand was taken for a left one in most 30 FPS bench runs.

The network sees the crop pooled by 2 (88×88, as the ParamNet's source) and scores it as a right
hand. Its logit is made antisymmetric under the mirror, logit(x) = f(x) − f(mirror(x)), so a
left hand scores exactly the negative of its mirror image: the classifier has no bias toward
either side, and the accuracy on right hands is the accuracy on left ones. Every sample is
augmented online as the cascade's training (DESIGN.md §3) and mirrored with probability ½.

`MODEL_DIR` gets `handedness.pt` (TorchScript: `forward(half (B, 1, 88, 88)) -> logit (B,)`)
and `handedness.json` (the command, data, seed, steps, and the accuracy on each `--eval` set);
the cascade's `manifest.json` there, if present, gets a `handedness` entry naming the file.
"""

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from . import geometry as g
from . import shards

FILE = "handedness.pt"
REPORT = "handedness.json"
WINDOW_PX = 64
# the transforms' errors a sample is jittered by (σ): the service classifies the window at the
# cascade's estimates, not at the truth
JITTER_T_MM, JITTER_ALPHA_RAD, JITTER_S = 6.0, math.radians(12.0), 0.05


class Handedness(nn.Module):
    """The ParamNet's window (B, 1, 64, 64) -> logit (B,) of "a right hand"."""

    def __init__(self) -> None:
        super().__init__()
        chans = [1, 16, 32, 32, 64]
        self.convs = nn.ModuleList(
            nn.Sequential(nn.Conv2d(a, b, 3, stride=2, padding=1), nn.BatchNorm2d(b), nn.ReLU())
            for a, b in zip(chans[:-1], chans[1:], strict=True)
        )
        self.fc = nn.Linear(64 * 4 * 4, 64)
        self.out = nn.Linear(64, 1)

    def score(self, x: torch.Tensor) -> torch.Tensor:
        # depth in [-1, 1] with background +1: shifted so that background is 0
        h = 1.0 - x
        for c in self.convs:
            h = c(h)
        h = F.relu(self.fc(h.flatten(1)))
        return self.out(h).squeeze(1)

    def forward(self, window: torch.Tensor) -> torch.Tensor:
        # A mirrored hand's window is this one with its rows reversed (the normalized frame's
        # y axis flips: tests/test_handedness.py), so a left hand scores minus its mirror.
        return self.score(window) - self.score(window.flip(-2))


def mirror(x: torch.Tensor, joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Cube images (B, 1, n, n) and joints mirrored in x: a right hand becomes a left one."""
    j = joints.clone()
    j[..., 0] = -j[..., 0]
    return x.flip(-1), j


def windows(
    half: torch.Tensor, joints: torch.Tensor, mean_bone_sum: float, gen: torch.Generator | None
) -> torch.Tensor:
    """The ParamNet windows of pooled crops at their joints' transforms, jittered with `gen`."""
    t, alpha, s = g.transforms_of(joints, mean_bone_sum)
    if gen is not None:
        b = t.size(0)
        t = t + JITTER_T_MM * torch.randn(b, 3, generator=gen)
        alpha = alpha + JITTER_ALPHA_RAD * torch.randn(b, generator=gen)
        s = s * (1.0 + JITTER_S * torch.randn(b, generator=gen)).clamp(0.8, 1.2)
    return g.normalize_window(half, t, alpha, s, WINDOW_PX)


def batch(
    data: shards.ShardSet, size: int, mean_bone_sum: float, gen: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """Augmented windows and their labels (1: right, as rendered; 0: mirrored)."""
    idx = torch.randint(len(data), (size,), generator=gen)
    # pooled first: the augmentation's warp at 88×88 costs a quarter of one at 176×176
    x = g.pool_depth(data.images[idx].float().unsqueeze(1), 2)
    a, beta, tau = g.sample_augmentation(size, gen)
    x, j = g.augment(x, data.joints[idx], a, beta, tau)
    flip = torch.rand(size, generator=gen) < 0.5
    xm, jm = mirror(x, j)
    x = torch.where(flip[:, None, None, None], xm, x)
    j = torch.where(flip[:, None, None], jm, j)
    return windows(x, j, mean_bone_sum, gen), (~flip).float()


@torch.no_grad()
def accuracy(
    model: Handedness, cascade: torch.jit.ScriptModule, data: shards.ShardSet, chunk: int = 256
) -> dict:
    """As the service classifies: each crop (right hands) and its mirror image (left hands)
    through the cascade's `forward`, the window at its estimates t, α, s. The share of each
    scored as the side it is."""
    model.eval()
    right = left = total = 0
    for i in range(0, len(data), chunk):
        x = data.images[i : i + chunk].float().unsqueeze(1)
        for img, want_right in ((x, True), (x.flip(-1), False)):
            half = g.pool_depth(img, 2)
            _, t, alpha, s = cascade.forward(img)
            z = model(g.normalize_window(half, t, alpha, s, WINDOW_PX))
            if want_right:
                right += int((z > 0).sum())
            else:
                left += int((z < 0).sum())
        total += x.size(0)
    model.train()
    n = max(total, 1)
    return {"frames": total, "right_as_right": right / n, "left_as_left": left / n}


def save(model: Handedness, model_dir: Path) -> None:
    """`model_dir/handedness.pt`: the classifier in eval mode, scripted and frozen."""
    model.eval()
    torch.jit.freeze(torch.jit.script(model)).save(str(model_dir / FILE))


def name_in_manifest(model_dir: Path) -> None:
    """The cascade's `manifest.json` there names the classifier (the estimator loads it)."""
    path = model_dir / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["handedness"] = {"file": FILE, "window_px": WINDOW_PX}
    path.write_text(json.dumps(manifest, indent=2) + "\n")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="train the handedness classifier")
    p.add_argument("--data", required=True, help="training shards (right hands)")
    p.add_argument(
        "--model",
        required=True,
        help="the exported cascade (its manifest's mean bone sum, "
        "its estimates for --eval); the classifier is written beside it",
    )
    p.add_argument("--eval", nargs="*", default=[], help="shard folders to report accuracy on")
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--limit", type=int, default=None, help="at most this many training frames")
    p.add_argument("--log-every", type=int, default=200)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    t0 = time.time()
    model_dir = Path(args.model)
    manifest = json.loads((model_dir / "manifest.json").read_text())
    mean_bone_sum = float(manifest["mean_bone_sum_mm"])
    data = shards.load(args.data, args.limit)
    print(f"{len(data)} training frames from {args.data} ({time.time() - t0:.1f} s)", flush=True)
    model = Handedness()
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    gen = torch.Generator().manual_seed(args.seed)
    log = []
    t0 = time.time()
    running = 0.0
    for step in range(1, args.steps + 1):
        frac = (step - 1) / max(args.steps - 1, 1)
        for group in opt.param_groups:  # cosine from lr to lr / 100
            group["lr"] = args.lr * (0.01 + 0.99 * 0.5 * (1.0 + math.cos(math.pi * frac)))
        x, y = batch(data, args.batch, mean_bone_sum, gen)
        loss = F.binary_cross_entropy_with_logits(model(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        running += float(loss.detach())
        if step % args.log_every == 0:
            rate = step / (time.time() - t0)
            line = {"step": step, "loss": running / args.log_every, "seconds": time.time() - t0}
            log.append(line)
            loss_now = line["loss"]
            print(f"step {step:6d}/{args.steps} loss {loss_now:.4f} {rate:.1f} steps/s", flush=True)
            running = 0.0
    out = model_dir
    model.eval()
    save(model, out)
    report = {
        "file": FILE,
        "input": "the ParamNet's window at the cascade's t, alpha_z, s, (B, 1, 64, 64)",
        "output": "logit of a right hand, (B,); a mirrored window scores its negative",
        "training": {
            "command": " ".join(["python", "-m", "kinehand_training.handedness", *sys.argv[1:]]),
            "data": str(args.data),
            "data_manifest": data.manifest,
            "frames": len(data),
            "steps": args.steps,
            "batch": args.batch,
            "lr": args.lr,
            "seed": args.seed,
            "threads": args.threads,
            "seconds": time.time() - t0,
            "log": log,
        },
        "eval": {},
    }
    cascade = torch.jit.load(str(model_dir / manifest.get("export", {}).get("file", "cascade.pt")))
    for path in args.eval:
        report["eval"][path] = accuracy(model, cascade, shards.load(path))
        print(f"{path}: {report['eval'][path]}", flush=True)
    (out / REPORT).write_text(json.dumps(report, indent=1) + "\n")
    name_in_manifest(model_dir)
    print(f"wrote {out / FILE} and {out / REPORT}", flush=True)


if __name__ == "__main__":
    main()
