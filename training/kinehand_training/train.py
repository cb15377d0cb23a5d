"""Stage-wise training of a cascade variant and its TorchScript export (paper Sec. IV,
docs/DESIGN.md §4).

    python -m kinehand_training.train --data DIR --out DIR [--kind variable|fixed|direct]
        [--net cnn|pcnn|resnet] [--aux-net cnn|pcnn] [--stages box,rot,scale|none]
        [--steps box=N,rot=N,scale=N,param=N]
        [--from RUN_DIR] [--batch 32] [--lr 1e-4] [--seed 0] [--threads 2]

The four networks are trained one after another, the earlier ones frozen: BoxNet on t,
RotNet on α_z (wrap-aware loss 2·(1 - cos Δα)), ScaleNet on s, the ParamNet on
L_joint = ½ Σ‖j_est - j_gt‖² (in the normalized frame, mm²) plus CONSTR_WEIGHT · L_constr.
Every sample is augmented online (DESIGN.md §3). `--from` takes the trained Box/Rot/ScaleNet of
another run (the variants of the paper's tables share one normalization cascade).

The run folder holds `checkpoint.pt` (written every `--checkpoint-every` steps and at each
stage's end; a rerun of the same command resumes from it), `log.jsonl` (one line per
`--log-every` steps: stage, step, mean loss, seconds), and at the end `cascade.pt` (frozen
TorchScript) and `manifest.json`.
"""

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import torch

from . import geometry as g
from . import shards
from .cascade import AUX_PCNN, PARAM_PCNN, STAGES, Cascade, Joints
from .fkine import LAYOUT_VERSION, joint_limits, l_constr

# mm² per rad²: a 5° violation of one angle costs as much as a 12 mm error of one joint
CONSTR_WEIGHT = 1.0e4
PHASES = ("box", "rot", "scale", "param")
# What else a checkpoint's networks depend on, and its value in checkpoints older than it.
ARCH_KEYS = ("aux_net", "param_pcnn", "aux_pcnn")
ARCH_DEFAULTS = {"aux_net": "cnn", "param_pcnn": PARAM_PCNN, "aux_pcnn": AUX_PCNN}
FORMAT = "kinehand-cascade"
FORMAT_VERSION = 1


def parse_steps(text: str) -> dict[str, int]:
    steps = {}
    for part in text.split(","):
        name, _, n = part.partition("=")
        if name not in PHASES or not n.isdigit():
            raise argparse.ArgumentTypeError(f"bad step budget {part!r}: want e.g. param=12000")
        steps[name] = int(n)
    return steps


def parse_stages(text: str) -> tuple[str, ...]:
    if text in ("", "none"):
        return ()
    stages = tuple(text.split(","))
    for s in stages:
        if s not in STAGES:
            raise argparse.ArgumentTypeError(f"unknown stage {s!r} (box, rot, scale or none)")
    return stages


def variant_name(kind: str, net: str, stages: tuple[str, ...]) -> str:
    return f"{kind}-{net}" + ("-" + "-".join(stages) if stages else "")


def cascade_of(args: dict | argparse.Namespace, mean_shape: torch.Tensor) -> Cascade:
    """The cascade a run's arguments describe (checkpoints written before the patch CNNs
    have no aux-net or layout keys: the basic CNN then)."""
    a = args if isinstance(args, dict) else vars(args)
    return Cascade(
        a["kind"],
        a["net"],
        tuple(a["stages"]),
        mean_shape,
        a["crop_px"],
        aux_net=a.get("aux_net", "cnn"),
        param_pcnn=a.get("param_pcnn", PARAM_PCNN),
        aux_pcnn=a.get("aux_pcnn", AUX_PCNN),
    )


class Trainer:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.out = Path(args.out)
        self.out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        self.data = shards.load(args.data, limit=args.limit)
        self.load_seconds = time.perf_counter() - t0
        n = len(self.data)
        print(f"{n} training frames from {args.data} ({self.load_seconds:.1f} s)", flush=True)
        # training-set statistics: the scale reference and the mean (normalized) shape. A
        # cascade taken from another run (--from) keeps that run's reference: its ScaleNet
        # estimates s relative to it.
        self.mean_bone_sum = float(g.bone_sum(self.data.joints).mean())
        if args.from_run:
            theirs = torch.load(Path(args.from_run) / "checkpoint.pt", weights_only=False)
            self.mean_bone_sum = float(theirs["mean_bone_sum"])
        known = self.data.has_params
        if not bool(known.any()):
            raise ValueError("the training data has no hand parameters (has_params all 0)")
        shapes = self.data.params[known, 6:36]
        if "scale" in args.stages:
            s = g.bone_sum(self.data.joints[known]) / self.mean_bone_sum
            shapes = shapes / s[:, None]
        self.mean_shape = shapes.mean(0)
        self.model = cascade_of(args, self.mean_shape)
        self.joints = Joints(args.kind)
        self.low, self.up = joint_limits()
        self.log_path = self.out / "log.jsonl"
        self.state = {"phase": 0, "step": 0, "seconds": {}, "final_loss": {}}
        self.optimizer: torch.optim.Optimizer | None = None
        self.phase_steps = {p: (args.steps.get(p, 0) if self.active(p) else 0) for p in PHASES}
        self.shared_from: str | None = None
        if args.from_run:
            self.take_cascade(Path(args.from_run))

    def active(self, phase: str) -> bool:
        return phase == "param" or phase in self.args.stages

    def take_cascade(self, run: Path) -> None:
        """Box/Rot/ScaleNet from another run's final checkpoint; those phases are done."""
        ck = torch.load(run / "checkpoint.pt", weights_only=False)
        for key in ("aux_net", "aux_pcnn"):
            theirs_k = ck["args"].get(key, ARCH_DEFAULTS[key])
            if theirs_k != vars(self.args)[key]:
                raise ValueError(
                    f"{run} has --{key.replace('_', '-')} {theirs_k}, not {vars(self.args)[key]}"
                )
        theirs = ck["model"]
        mine = self.model.state_dict()
        for phase in STAGES:
            if not self.active(phase):
                continue
            if phase not in ck["manifest_stages"]:
                raise ValueError(f"{run} has no trained {phase} stage")
            for k in mine:
                if k.startswith(phase + "."):
                    mine[k] = theirs[k]
            self.phase_steps[phase] = 0
            self.state["seconds"][phase] = 0.0
        self.model.load_state_dict(mine)
        self.shared_from = str(run)
        self.shared_steps = ck.get("steps", {})

    # -- checkpoints ----------------------------------------------------------------------

    def checkpoint_path(self) -> Path:
        return self.out / "checkpoint.pt"

    def save(self) -> None:
        ck = {
            "model": self.model.state_dict(),
            "optimizer": self.optimizer.state_dict() if self.optimizer else None,
            "state": self.state,
            "args": vars(self.args),
            "mean_bone_sum": self.mean_bone_sum,
            "manifest_stages": [p for p in STAGES if self.active(p)],
            "steps": self.phase_steps,
        }
        tmp = self.checkpoint_path().with_suffix(".tmp")
        torch.save(ck, tmp)
        os.replace(tmp, self.checkpoint_path())

    def resume(self) -> bool:
        p = self.checkpoint_path()
        if not p.exists():
            return False
        ck = torch.load(p, weights_only=False)
        for key in ("kind", "net", "stages", "crop_px", "data", *ARCH_KEYS):
            if ck["args"].get(key, ARCH_DEFAULTS.get(key)) != vars(self.args)[key]:
                raise ValueError(
                    f"{p} was written with --{key} {ck['args'][key]}, not {vars(self.args)[key]}:"
                    " use another --out"
                )
        if ck["args"].get("constr_weight", CONSTR_WEIGHT) != self.args.constr_weight:
            raise ValueError(f"{p} was written with another --constr-weight: use another --out")
        self.model.load_state_dict(ck["model"])
        self.state = ck["state"]
        self._pending_optimizer = ck["optimizer"]
        where = (
            f"{PHASES[self.state['phase']]} step {self.state['step']}"
            if self.state["phase"] < len(PHASES)
            else "the export (training done)"
        )
        print(f"resuming at {where}", flush=True)
        return True

    # -- one step -------------------------------------------------------------------------

    def batch(self, phase_index: int, step: int) -> tuple[torch.Tensor, torch.Tensor]:
        """A deterministic augmented batch for (seed, phase, step): resuming repeats it."""
        gen = torch.Generator().manual_seed(
            self.args.seed * 1_000_003 + phase_index * 10_000_019 + step
        )
        idx = torch.randint(len(self.data), (self.args.batch,), generator=gen)
        x = self.data.images[idx].float().unsqueeze(1)
        j = self.data.joints[idx]
        a, beta, tau = g.sample_augmentation(self.args.batch, gen)
        return g.augment(x, j, a, beta, tau)

    def loss(self, phase: str, x: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
        m = self.model
        t_gt, alpha_gt, s_gt = g.transforms_of(j, self.mean_bone_sum)
        upto = PHASES.index(phase)
        with torch.no_grad():
            half, quarter, t, alpha, s = m.normalization(x, upto)
        if phase == "box":
            t = m.box_estimate(quarter)
            return ((t - t_gt) ** 2).sum(1).mean()
        if phase == "rot":
            est = m.rot_estimate(m.window(quarter, t, alpha, s, m.aux_px))
            return (2.0 * (1.0 - torch.cos(est - alpha_gt))).mean()
        if phase == "scale":
            est = m.scale_estimate(m.window(quarter, t, alpha, s, m.aux_px))
            return (((est - s_gt) / 0.01) ** 2).mean()
        out = m.params_of(m.param(m.window(half, t, alpha, s, m.crop_px)))
        target = g.to_normalized(j, t, alpha, s)
        est_j = self.joints(out)
        l_joint = 0.5 * ((est_j - target) ** 2).sum((1, 2)).mean()
        if self.args.kind == "direct":
            return l_joint
        return l_joint + self.args.constr_weight * l_constr(
            out[:, 36:61], self.low, self.up
        ) / x.size(0)

    def learning_rate(self, step: int, steps: int) -> float:
        """Constant `--lr`, or with `--lr-decay cosine` from `--lr` down to `--lr` / 100
        over each phase."""
        lr = self.args.lr
        if self.args.lr_decay == "none":
            return lr
        low = lr / 100.0
        return low + 0.5 * (lr - low) * (1.0 + math.cos(math.pi * step / max(steps, 1)))

    def network(self, phase: str) -> torch.nn.Module:
        return getattr(self.model, phase)

    # -- the run --------------------------------------------------------------------------

    def run(self) -> None:
        torch.manual_seed(self.args.seed)
        self._pending_optimizer = None
        self.steps_run = 0
        self.resume()
        for pi, phase in enumerate(PHASES):
            if pi < self.state["phase"]:
                continue
            steps = self.phase_steps[phase]
            if steps == 0:
                self.state["phase"] = pi + 1
                self.state["step"] = 0
                continue
            net = self.network(phase)
            if self.args.net == "resnet" and phase == "param":
                # oneDNN's NHWC kernels: a ResNet step at batch 32 on one core took 338 ms
                # instead of 478 ms; the export goes back to the default layout
                net.to(memory_format=torch.channels_last)
            self.model.eval()
            net.train()
            for p in self.model.parameters():
                p.requires_grad_(False)
            for p in net.parameters():
                p.requires_grad_(True)
            self.optimizer = torch.optim.Adam(net.parameters(), lr=self.args.lr)
            if self._pending_optimizer is not None and self.state["step"] > 0:
                self.optimizer.load_state_dict(self._pending_optimizer)
            self._pending_optimizer = None
            start = self.state["step"]
            window_loss, window_n = 0.0, 0
            t_phase = time.perf_counter() - self.state["seconds"].get(phase, 0.0)
            t_window = time.perf_counter()
            for step in range(start, steps):
                if self.args.stop_after is not None and self.steps_run >= self.args.stop_after:
                    self.save()
                    print(f"stopped after {self.steps_run} steps (--stop-after)", flush=True)
                    return
                self.steps_run += 1
                for group in self.optimizer.param_groups:
                    group["lr"] = self.learning_rate(step, steps)
                x, j = self.batch(pi, step)
                loss = self.loss(phase, x, j)
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"{phase} step {step}: loss {loss.item()}")
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                self.optimizer.step()
                window_loss += loss.item()
                window_n += 1
                done = step + 1
                if done % self.args.log_every == 0 or done == steps:
                    now = time.perf_counter()
                    rate = window_n / max(now - t_window, 1e-9)
                    mean = window_loss / window_n
                    rec = {
                        "phase": phase,
                        "step": done,
                        "steps": steps,
                        "loss": mean,
                        "seconds": now - t_phase,
                    }
                    with self.log_path.open("a") as f:
                        f.write(json.dumps(rec) + "\n")
                    eta = (steps - done) / rate
                    print(
                        f"{phase:5s} {done:6d}/{steps} loss {mean:10.4f} "
                        f"{rate:5.1f} steps/s eta {eta / 60:5.1f} min",
                        flush=True,
                    )
                    self.state["final_loss"][phase] = mean
                    window_loss, window_n, t_window = 0.0, 0, now
                self.state["step"] = done
                self.state["seconds"][phase] = time.perf_counter() - t_phase
                if done % self.args.checkpoint_every == 0 and done < steps:
                    self.save()
            self.state["phase"] = pi + 1
            self.state["step"] = 0
            self.save()
        self.export()

    def export(self) -> None:
        from .export import export_cascade

        self.model.to(memory_format=torch.contiguous_format)
        args = self.args
        name = variant_name(args.kind, args.net, args.stages)
        training = {
            "command": " ".join(["python", "-m", "kinehand_training.train", *sys.argv[1:]]),
            "data": str(args.data),
            "data_manifest": self.data.manifest,
            "frames": len(self.data),
            "subjects": sorted({int(s) for s in self.data.subject.tolist()}),
            "steps": self.phase_steps,
            "batch": args.batch,
            "lr": args.lr,
            "lr_decay": args.lr_decay,
            "seed": args.seed,
            "seconds": self.state["seconds"],
            "final_loss": self.state["final_loss"],
            "augmentation": "DESIGN.md §3: scale N(1,0.075) in [0.75,1.25], "
            "rotation U(-180°,180°), translation N(0,4 mm) in ±15 mm per axis",
            "constr_weight_mm2_per_rad2": args.constr_weight if args.kind != "direct" else 0.0,
            "threads": args.threads,
        }
        if self.shared_from:
            training["cascade_from"] = self.shared_from
            training["cascade_steps"] = self.shared_steps
        manifest = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "layout_version": LAYOUT_VERSION,
            "name": name,
            "variant": {
                "kind": args.kind,
                "net": args.net,
                "aux_net": args.aux_net,
                "stages": list(args.stages),
            },
            "arch": {"param_pcnn": self.model.param_pcnn, "aux_pcnn": self.model.aux_pcnn},
            "patches": self.model.patches(),
            "input_px": g.INPUT_PX,
            "cube_edge_mm": g.CUBE_EDGE_MM,
            "crop_px": args.crop_px,
            "aux_px": self.model.aux_px,
            "window_mm": g.WINDOW_MM,
            "outputs": "joints" if args.kind == "direct" else "params",
            "output_size": 63 if args.kind == "direct" else 61,
            "mean_bone_sum_mm": self.mean_bone_sum,
            "mean_shape": [float(v) for v in self.mean_shape],
            "training": training,
        }
        sample = self.data.images[: min(8, len(self.data))].float()
        export_cascade(self.model, manifest, self.out, sample)
        print(f"exported {name} to {self.out}", flush=True)


def inherit_aux(args: argparse.Namespace) -> None:
    """Box/Rot/ScaleNet settings not given: those of the `--from` run (whose networks are
    taken), else the defaults."""
    theirs = {}
    if args.from_run:
        ck = torch.load(Path(args.from_run) / "checkpoint.pt", weights_only=False)
        theirs = ck["args"]
    for key in ("aux_net", "aux_pcnn"):
        if getattr(args, key) is None:
            setattr(args, key, theirs.get(key, ARCH_DEFAULTS[key]))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", required=True, help="training shard folder")
    p.add_argument("--out", required=True, help="run folder (checkpoint, log, export)")
    p.add_argument("--kind", default="variable", choices=("variable", "fixed", "direct"))
    p.add_argument("--net", default="cnn", choices=("cnn", "pcnn", "resnet"), help="ParamNet")
    p.add_argument(
        "--aux-net",
        default=None,
        choices=("cnn", "pcnn"),
        help="Box/Rot/ScaleNet kind (default: that of the --from run, else cnn)",
    )
    p.add_argument("--param-pcnn", default=PARAM_PCNN, help="the patch-CNN ParamNet's layout")
    p.add_argument(
        "--aux-pcnn",
        default=None,
        help="the patch-CNN Box/Rot/ScaleNet layout (default: the --from run's, else cascade.py's)",
    )
    p.add_argument("--stages", type=parse_stages, default=("box", "rot", "scale"))
    p.add_argument(
        "--steps", type=parse_steps, default=parse_steps("box=3000,rot=4000,scale=2000,param=12000")
    )
    p.add_argument("--from", dest="from_run", help="take Box/Rot/ScaleNet from this run folder")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument(
        "--constr-weight",
        type=float,
        default=CONSTR_WEIGHT,
        help="weight of L_constr in mm²/rad² (ParamNet of the hand-model kinds)",
    )
    p.add_argument("--lr", type=float, default=1e-4, help="Adam learning rate (the paper: 1e-4)")
    p.add_argument("--lr-decay", default="none", choices=("none", "cosine"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--crop-px", type=int, default=64)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--limit", type=int, default=None, help="use only the first N frames")
    p.add_argument(
        "--stop-after",
        type=int,
        default=None,
        help="checkpoint and stop after this many steps (rerun the command to go on)",
    )
    p.add_argument("--log-every", type=int, default=100)
    p.add_argument("--checkpoint-every", type=int, default=1000)
    args = p.parse_args(argv)
    inherit_aux(args)
    torch.set_num_threads(args.threads)
    if args.batch < 1 or args.lr <= 0 or not math.isfinite(args.lr):
        p.error("--batch must be >= 1 and --lr > 0")
    Trainer(args).run()


if __name__ == "__main__":
    main()
