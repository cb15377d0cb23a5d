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
from dataclasses import dataclass
from pathlib import Path

import torch

from . import geometry as g
from . import shards, stream
from .cascade import AUX_PCNN, PARAM_PCNN, STAGES, Cascade, Joints
from .fkine import LAYOUT_VERSION, joint_limits, l_constr

# mm² per rad²: a 5° violation of one angle costs as much as a 12 mm error of one joint
CONSTR_WEIGHT = 1.0e4
PHASES = ("box", "rot", "scale", "param")
# What else a checkpoint's networks depend on, and its value in checkpoints older than it.
ARCH_KEYS = ("aux_net", "param_pcnn", "aux_pcnn")
ARCH_DEFAULTS = {"aux_net": "cnn", "param_pcnn": PARAM_PCNN, "aux_pcnn": AUX_PCNN}
# What a checkpoint's batches also depend on, and its value in checkpoints older than it.
RESUME_DEFAULTS = {
    **ARCH_DEFAULTS,
    "stream_seed": 100_000,
    "stream_block": 8192,
    "stream_reuse": 2,
    "stream_stats": 4096,
}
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


@dataclass
class Batch:
    """One training batch: the un-augmented crops pooled by 2 and by 4, the augmented
    joints, and the augmentation (scale a, rotation β, translation τ) that every network
    input is sampled through."""

    half: torch.Tensor  # (B, 1, 88, 88)
    quarter: torch.Tensor  # (B, 1, 44, 44)
    joints: torch.Tensor  # (B, 21, 3) augmented, cube frame mm
    a: torch.Tensor  # (B,)
    beta: torch.Tensor  # (B,) rad
    tau: torch.Tensor  # (B, 3) mm

    def box_input(self) -> torch.Tensor:
        """BoxNet's input: the augmented crop pooled by 4, (B, 1, 44, 44)."""
        return g.augmented_image(self.quarter, self.a, self.beta, self.tau)

    def window(
        self, source: torch.Tensor, t: torch.Tensor, alpha: torch.Tensor, s: torch.Tensor, px: int
    ) -> torch.Tensor:
        """The window at (t, α, s) of the augmented crop, from `source` (half or quarter)."""
        return g.augmented_window(source, self.a, self.beta, self.tau, t, alpha, s, px)


class TrainedNet(torch.nn.Module):
    """The network a phase trains, with the run's arithmetic: under bf16 autocast
    (`--precision bf16`) all but the linear output layer, which stays float32 (Λ's 8-bit
    mantissa in bf16 would be 0.1 mm of quantization noise on every joint). The module that
    DDP wraps."""

    def __init__(self, net: torch.nn.Module, bf16: bool):
        super().__init__()
        self.net = net
        self.bf16 = bf16

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.bf16:
            return self.net(x)
        with torch.autocast(x.device.type, dtype=torch.bfloat16):
            h = self.net.head[:-1](self.net.features(x))
        return self.net.head[-1](h.float())


class Trainer:
    def __init__(self, args: argparse.Namespace):
        self.args = args
        # torchrun: this process's share of every batch (rank r of W takes the r-th W-th of
        # the batch one process would draw, so W processes step as one does)
        self.rank, self.world = dist_rank_world()
        self.device = torch.device(args.device)
        if self.device.type == "cuda" and self.world > 1:
            self.device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
        self.out = Path(args.out)
        self.out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        self.streaming = stream.is_stream(args.data)
        self.sources: dict[int, stream.StreamSource] = {}
        if self.streaming:
            # the statistics from the first frames of the first phase's stream
            self.data = None
            frames = stream.read_frames(
                self.stream_options(), self.stream_seed(0), 0, args.stream_stats,
                threads=args.stream_threads,
            )  # fmt: skip
            stat_joints = torch.from_numpy(frames["joints"].copy())
            stat_params = torch.from_numpy(frames["params"].copy())
            known = torch.from_numpy(frames["has_params"] == 1)
            what = f"{len(frames)} frames of the stream for the statistics"
        else:
            self.data = shards.load_pooled(args.data, limit=args.limit)
            d = self.data
            stat_joints, stat_params, known = d.joints, d.params, d.has_params
            what = f"{len(self.data)} training frames"
        self.load_seconds = time.perf_counter() - t0
        print(f"{what} from {args.data} ({self.load_seconds:.1f} s)", flush=True)
        # training-set statistics: the scale reference and the mean (normalized) shape. A
        # cascade taken from another run (--from) keeps that run's reference: its ScaleNet
        # estimates s relative to it.
        self.mean_bone_sum = float(g.bone_sum(stat_joints).mean())
        if args.from_run:
            theirs = torch.load(Path(args.from_run) / "checkpoint.pt", weights_only=False)
            self.mean_bone_sum = float(theirs["mean_bone_sum"])
        if not bool(known.any()):
            raise ValueError("the training data has no hand parameters (has_params all 0)")
        shapes = stat_params[known, 6:36]
        if "scale" in args.stages:
            s = g.bone_sum(stat_joints[known]) / self.mean_bone_sum
            shapes = shapes / s[:, None]
        self.mean_shape = shapes.mean(0)
        torch.manual_seed(args.seed)  # the initial weights: a function of --seed
        self.model = cascade_of(args, self.mean_shape).to(self.device)
        self.joints = Joints(args.kind).to(self.device)
        self.low, self.up = joint_limits(device=self.device)
        self.lead = self.rank == 0  # the process that logs, checkpoints and exports
        self.log_path = self.out / "log.jsonl"
        self.state = {"phase": 0, "step": 0, "seconds": {}, "final_loss": {}}
        self.optimizer: torch.optim.Optimizer | None = None
        self.phase_steps = {p: (args.steps.get(p, 0) if self.active(p) else 0) for p in PHASES}
        self.shared_from: str | None = None
        if args.from_run:
            self.take_cascade(Path(args.from_run))

    def stream_options(self) -> str:
        return self.args.data[len(stream.PREFIX) :]

    def stream_seed(self, phase_index: int) -> int:
        """The base seed of a phase's stream (cli/src/commands/data/stream.rs)."""
        return self.args.stream_seed + phase_index * stream.PHASE_SEEDS

    def source(self, phase_index: int) -> "stream.StreamSource":
        if phase_index not in self.sources:
            a = self.args
            self.sources[phase_index] = stream.StreamSource(
                self.stream_options(), self.stream_seed(phase_index), a.stream_block,
                a.stream_reuse, a.batch, a.seed, a.stream_threads, part=(self.rank, self.world),
            )  # fmt: skip
        return self.sources[phase_index]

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
        if not self.lead:
            return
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
        ck = torch.load(p, weights_only=False, map_location=self.device)
        for key in ("kind", "net", "stages", "crop_px", "data", "batch", *RESUME_DEFAULTS):
            if ck["args"].get(key, RESUME_DEFAULTS.get(key)) != vars(self.args)[key]:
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

    def batch(self, phase_index: int, step: int) -> Batch:
        """A deterministic augmented batch for (seed, phase, step): resuming repeats it."""
        gen = torch.Generator().manual_seed(
            self.args.seed * 1_000_003 + phase_index * 10_000_019 + step
        )
        B = self.args.batch
        mine = slice(self.rank * B // self.world, (self.rank + 1) * B // self.world)
        if self.streaming:
            # each process renders and draws from its own part of every block
            frames, idx = self.source(phase_index).draw(step)
        else:
            frames = self.data
            idx = torch.randint(len(self.data), (B,), generator=gen)[mine]
        a, beta, tau = (v[mine] for v in g.sample_augmentation(B, gen))
        d = self.device
        return Batch(
            half=frames.half[idx].to(d).float(),
            quarter=frames.quarter[idx].to(d).float(),
            joints=g.augment_joints(frames.joints[idx], a, beta, tau).to(d),
            a=a.to(d),
            beta=beta.to(d),
            tau=tau.to(d),
        )

    def estimates(self, b: Batch, upto: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """`Cascade.estimates` on the augmented batch: t, α, s of the enabled stages before
        stage `upto`, each window sampled through the augmentation."""
        m = self.model
        B, d = b.a.size(0), b.a.device
        t, alpha, s = torch.zeros(B, 3, device=d), torch.zeros(B, device=d), torch.ones(B, device=d)
        if m.use_box and upto > 0:
            t = m.box_estimate(b.box_input())
        if m.use_rot and upto > 1:
            alpha = m.rot_estimate(b.window(b.quarter, t, alpha, s, m.aux_px))
        if m.use_scale and upto > 2:
            s = m.scale_estimate(b.window(b.quarter, t, alpha, s, m.aux_px))
        return t, alpha, s

    def loss(self, phase: str, b: Batch) -> torch.Tensor:
        m = self.model
        t_gt, alpha_gt, s_gt = g.transforms_of(b.joints, self.mean_bone_sum)
        upto = PHASES.index(phase)
        with torch.no_grad():
            t, alpha, s = self.estimates(b, upto)
        net = self.trained
        if phase == "box":
            t = m.box_unit_mm * net(b.box_input())
            return ((t - t_gt) ** 2).sum(1).mean()
        if phase == "rot":
            est = net(b.window(b.quarter, t, alpha, s, m.aux_px)).squeeze(1)
            return (2.0 * (1.0 - torch.cos(est - alpha_gt))).mean()
        if phase == "scale":
            est = 1.0 + m.scale_unit * net(b.window(b.quarter, t, alpha, s, m.aux_px)).squeeze(1)
            return (((est - s_gt) / 0.01) ** 2).mean()
        out = m.params_of(net(b.window(b.half, t, alpha, s, m.crop_px)))
        target = g.to_normalized(b.joints, t, alpha, s)
        est_j = self.joints(out)
        l_joint = 0.5 * ((est_j - target) ** 2).sum((1, 2)).mean()
        if self.args.kind == "direct":
            return l_joint
        return l_joint + self.args.constr_weight * l_constr(
            out[:, 36:61], self.low, self.up
        ) / b.a.size(0)

    def learning_rate(self, step: int, steps: int) -> float:
        """Constant `--lr`, or with `--lr-decay cosine` from `--lr` down to `--lr` / 100
        over each phase; with `--lr-warmup N` the first N steps of a phase rise linearly to it
        from a tenth of it (large batches take larger rates, which the first steps of a fresh
        network do not bear)."""
        lr = self.args.lr
        warm = min(self.args.lr_warmup, max(steps - 1, 0))
        if step < warm:
            return lr * (0.1 + 0.9 * step / warm)
        if self.args.lr_decay == "none":
            return lr
        low = lr / 100.0
        progress = (step - warm) / max(steps - warm, 1)
        return low + 0.5 * (lr - low) * (1.0 + math.cos(math.pi * progress))

    def network(self, phase: str) -> torch.nn.Module:
        return getattr(self.model, phase)

    def begin_phase(self, phase: str) -> None:
        """Only `phase`'s network trains (the others frozen, in eval mode); a new optimizer."""
        net = self.network(phase)
        # oneDNN's NHWC kernels for the network that trains: the patch CNN's step at batch 256
        # on one core took 0.9x the time, with bf16 0.7x (a ResNet step at batch 32: 338 ms
        # instead of 478 ms); the frozen ones run faster in the default layout (BoxNet at
        # batch 128: 1.30 ms against 1.69 ms), which the export keeps too
        self.model.to(memory_format=torch.contiguous_format)
        net.to(memory_format=torch.channels_last)
        self.model.eval()
        net.train()
        for p in self.model.parameters():
            p.requires_grad_(False)
        for p in net.parameters():
            p.requires_grad_(True)
        self.trained: torch.nn.Module = TrainedNet(net, self.args.precision == "bf16")
        if self.world > 1:
            from torch.nn.parallel import DistributedDataParallel

            ids = [self.device.index] if self.device.type == "cuda" else None
            self.trained = DistributedDataParallel(self.trained, device_ids=ids)
        # fused: one pass over all weights (the per-tensor loop was 13 µs per sample at 256)
        self.optimizer = torch.optim.Adam(net.parameters(), lr=self.args.lr, fused=True)

    def train_step(self, phase_index: int, step: int) -> float:
        """One optimizer step of the current phase on batch (phase, step); its loss."""
        phase = PHASES[phase_index]
        loss = self.loss(phase, self.batch(phase_index, step))
        if not torch.isfinite(loss):
            raise FloatingPointError(f"{phase} step {step}: loss {loss.item()}")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        if self.world > 1:
            # the log's loss is the whole batch's, as one process would log it
            total = loss.detach().clone()
            torch.distributed.all_reduce(total)
            return total.item() / self.world
        return loss.item()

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
            self.begin_phase(phase)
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
                window_loss += self.train_step(pi, step)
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
                    eta = (steps - done) / rate
                    if self.lead:
                        with self.log_path.open("a") as f:
                            f.write(json.dumps(rec) + "\n")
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
        if self.lead:
            self.export()

    def data_record(self) -> dict:
        """What the manifest says of the training frames: the shards' manifest, frames and
        subjects; or the stream's options and, per phase, its base seed and the frames and
        subject ids it drew (every frame its own hand)."""
        if not self.streaming:
            return {
                "data_manifest": self.data.manifest,
                "frames": len(self.data),
                "subjects": sorted({int(s) for s in self.data.subject.tolist()}),
            }
        a = self.args
        phases = {}
        for pi, phase in enumerate(PHASES):
            steps = self.phase_steps[phase]
            if steps == 0:
                continue
            seen = self.source(pi).frames_seen(steps)
            first = self.stream_seed(pi) * 1000
            phases[phase] = {"base_seed": self.stream_seed(pi), "frames": seen,
                             "subject_ids": [first, first + seen - 1]}  # fmt: skip
        return {
            "data_manifest": {
                "stream": self.stream_options(),
                "block": a.stream_block,
                "reuse": a.stream_reuse,
                "phases": phases,
            },
            "frames": sum(p["frames"] for p in phases.values()),
            # every training hand is its own subject, none of any test seed's (the ids above)
            "subjects": [],
        }

    def export(self) -> None:
        from .export import export_cascade

        self.model.to(device="cpu", memory_format=torch.contiguous_format)
        args = self.args
        name = variant_name(args.kind, args.net, args.stages)
        training = {
            "command": " ".join(["python", "-m", "kinehand_training.train", *sys.argv[1:]]),
            "data": str(args.data),
            **self.data_record(),
            "steps": self.phase_steps,
            "batch": args.batch,
            "lr": args.lr,
            "lr_decay": args.lr_decay,
            "lr_warmup": args.lr_warmup,
            "seed": args.seed,
            "seconds": self.state["seconds"],
            "final_loss": self.state["final_loss"],
            "augmentation": "DESIGN.md §3: scale N(1,0.075) in [0.75,1.25], "
            "rotation U(-180°,180°), translation N(0,4 mm) in ±15 mm per axis",
            "constr_weight_mm2_per_rad2": args.constr_weight if args.kind != "direct" else 0.0,
            "threads": args.threads,
            "precision": args.precision,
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
        if self.streaming:
            sample = stream.read_frames(self.stream_options(), self.stream_seed(0), 0, 8, True)
            sample = torch.from_numpy(sample["crop"].copy())
        else:
            sample = self.data.sample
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


def dist_rank_world() -> tuple[int, int]:
    """(rank, world size) of this process: (0, 1) unless started by torchrun."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def start_distributed(device: str) -> None:
    """Joins torchrun's process group (gloo on the CPU, NCCL on CUDA) when WORLD_SIZE > 1."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return
    import torch.distributed as dist

    if not dist.is_initialized():
        backend = "nccl" if device == "cuda" else "gloo"
        if device == "cuda":
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", 0)))
        dist.init_process_group(backend=backend)


def cpu_has_bf16() -> bool:
    """Whether this CPU runs bf16 matrix products natively (AVX512-BF16 or AMX-BF16); on
    others oneDNN emulates them, slower than float32."""
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return " avx512_bf16" in flags or " amx_bf16" in flags


def resolve_precision(args: argparse.Namespace) -> str:
    """`--precision auto` made concrete; a run being resumed keeps the precision it began
    with (its checkpoint's), whatever this machine has."""
    ck = Path(args.out) / "checkpoint.pt"
    if ck.exists():
        theirs = torch.load(ck, weights_only=False)["args"].get("precision", "fp32")
        if args.precision not in ("auto", theirs):
            raise SystemExit(f"{ck} was trained with --precision {theirs}: use another --out")
        return theirs
    if args.precision != "auto":
        return args.precision
    if args.device == "cuda":
        return "bf16"
    return "bf16" if cpu_has_bf16() else "fp32"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument(
        "--data",
        required=True,
        help="training shard folder, or stream:OPTIONS for fresh frames from "
        "`kinehand data stream OPTIONS` (stream.py)",
    )
    p.add_argument(
        "--stream-seed", type=int, default=100_000, help="the stream's base seed (phase 0)"
    )
    p.add_argument("--stream-block", type=int, default=8192, help="frames per stream block")
    p.add_argument("--stream-reuse", type=int, default=2, help="passes over each block")
    p.add_argument("--stream-threads", type=int, default=1, help="the renderer's threads")
    p.add_argument(
        "--stream-stats",
        type=int,
        default=stream.STATS_FRAMES,
        help="the first frames of the stream that the scale reference and mean shape come from",
    )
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
    p.add_argument("--lr-warmup", type=int, default=0, help="steps of linear warm-up per phase")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--crop-px", type=int, default=64)
    p.add_argument("--threads", type=int, default=2, help="libtorch threads per process")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument(
        "--precision",
        default="auto",
        choices=("auto", "fp32", "bf16"),
        help="the trained network's arithmetic: bf16 autocast (float32 weights and output "
        "layer) or float32; auto: bf16 where the CPU has bf16 instructions (AVX512-BF16, AMX) "
        "or on CUDA, else fp32. A resumed run keeps its checkpoint's.",
    )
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
    args.precision = resolve_precision(args)
    start_distributed(args.device)
    torch.set_num_threads(args.threads)
    if args.batch < 1 or args.lr <= 0 or not math.isfinite(args.lr):
        p.error("--batch must be >= 1 and --lr > 0")
    Trainer(args).run()


if __name__ == "__main__":
    main()
