"""The trainer's speed, stage by stage, in samples per second.

    python -m kinehand_training.bench [--threads 1] [--batch 32] [--steps 60] [--data DIR]
        [--stages box,rot,scale,param] [--tree PATH] [--profile]

Run from `training/`. Each stage trains the default model's networks (cascade.py's layouts,
patch CNNs) as `train.py` does, the earlier stages frozen in front (untrained: their weights
do not change the cost), for `--warmup` steps and then `--steps` timed ones (`--rounds`
times: the median is printed), and prints

    train STAGE: S samples/s, batch B, threads T, NETWORK

Without `--data` it makes its own data first: `kinehand data synth` (the release binary,
`KINEHAND_BIN` or ../target/release/kinehand) renders 2000 frames of four subjects into
../target/data/bench, once. `--tree PATH` times the `kinehand_training` package of another
checkout's `training/` folder (the previous build, for a ratio measured in one run); it needs
only that package's `train.main` and `Trainer` (older ones had no `begin_phase`/`train_step`:
their loop is rebuilt here). `--profile` prints libtorch's operator table of each stage. Each
line ends with the GFLOP/s the stage reaches (libtorch's FLOP counter over one step:
convolutions and matrix products, forward and backward) against this machine's float32 matrix
product (a 1024² `sgemm`).
"""

import argparse
import importlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

STAGE_NETWORKS = {"box": "BoxNet", "rot": "RotNet", "scale": "ScaleNet", "param": "ParamNet"}
HERE = Path(__file__).resolve().parent


def bench_data(root: Path) -> Path:
    """The bench's own shard folder (made once)."""
    out = root / "target" / "data" / "bench"
    if (out / "synth.json").exists():
        return out
    binary = Path(os.environ.get("KINEHAND_BIN", root / "target" / "release" / "kinehand"))
    if not binary.exists():
        sys.exit(
            f"{binary} is missing: build it (cargo build --release -p kinehand) or pass --data"
        )
    cmd = [str(binary), "data", "synth", "--seed", "1", "--subjects", "4"]
    cmd += ["--frames-per-subject", "500", "--frame-seed", "0", "--background", "--out", str(out)]
    print("making the bench data:", " ".join(cmd), flush=True)
    subprocess.run(cmd, check=True)
    return out


def trainer_of(train, argv: list[str]):
    """`train.main(argv)`'s Trainer, built but not run (works for any version of train.py)."""
    captured = []
    run = train.Trainer.run
    train.Trainer.run = lambda self: captured.append(self)
    try:
        train.main(argv)
    finally:
        train.Trainer.run = run
    return captured[0]


def stepper(train, trainer, phase: str):
    """A function that runs one training step of `phase` on batch `step`."""
    pi = train.PHASES.index(phase)
    if hasattr(trainer, "train_step"):
        trainer.begin_phase(phase)
        return lambda step: trainer.train_step(pi, step)
    # an older trainer: its run loop's body
    net = trainer.network(phase)
    trainer.model.eval()
    net.train()
    for p in trainer.model.parameters():
        p.requires_grad_(False)
    for p in net.parameters():
        p.requires_grad_(True)
    opt = torch.optim.Adam(net.parameters(), lr=trainer.args.lr)

    def step_old(step: int) -> float:
        x, j = trainer.batch(pi, step)
        loss = trainer.loss(phase, x, j)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return loss.item()

    return step_old


def sgemm_gflops(n: int = 1024, repeats: int = 20) -> float:
    """This machine's float32 matrix product rate on the bench's threads, GFLOP/s."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    t0 = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2 * n**3 * repeats / (time.perf_counter() - t0) / 1e9


def flops_per_sample(step, at: int, batch: int) -> float:
    """The arithmetic of one training step (libtorch's FLOP counter: convolutions and matrix
    products, forward and backward), per sample."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        step(at)
    return counter.get_total_flops() / batch


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--batch", type=int, default=None, help="default: the trainer's own")
    p.add_argument("--steps", type=int, default=60, help="timed steps per stage")
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument(
        "--rounds", type=int, default=3, help="timed windows per stage (the median is printed)"
    )
    p.add_argument("--data", default=None, help="a shard folder (default: the bench's own)")
    p.add_argument("--stages", default="box,rot,scale,param")
    p.add_argument("--tree", default=None, help="another checkout's training/ folder")
    p.add_argument("--extra", default="", help="more train.py arguments, space-separated")
    p.add_argument("--profile", action="store_true")
    args = p.parse_args(argv)
    root = HERE.parent.parent
    data = Path(args.data) if args.data else bench_data(root)
    if args.tree:
        sys.path.insert(0, str(Path(args.tree).resolve()))
        for name in [m for m in sys.modules if m.startswith("kinehand_training")]:
            del sys.modules[name]
    train = importlib.import_module("kinehand_training.train")
    cascade = importlib.import_module("kinehand_training.cascade")
    where = Path(train.__file__).resolve().parent.parent
    torch.set_num_threads(args.threads)
    sgemm = sgemm_gflops()
    print(
        f"trainer: {where}, data: {data}, torch {torch.__version__}, "
        f"sgemm {sgemm:.0f} GFLOP/s on {args.threads} thread(s)",
        flush=True,
    )
    for phase in args.stages.split(","):
        with tempfile.TemporaryDirectory() as out:
            argv = ["--data", str(data), "--out", out, "--net", "pcnn", "--aux-net", "pcnn"]
            argv += ["--threads", str(args.threads), "--log-every", "1000000"]
            if args.batch:
                argv += ["--batch", str(args.batch)]
            argv += args.extra.split()
            trainer = trainer_of(train, argv)
            batch = trainer.args.batch
            step = stepper(train, trainer, phase)
            for s in range(args.warmup):
                step(s)
            rates = []
            for r in range(args.rounds):
                t0 = time.perf_counter()
                for s in range(args.steps):
                    step(args.warmup + r * args.steps + s)
                rates.append(args.steps * batch / (time.perf_counter() - t0))
            rate = sorted(rates)[len(rates) // 2]
            gflops = rate * flops_per_sample(step, 0, batch) / 1e9
            a = vars(trainer.args)
            layout = (
                a.get("param_pcnn", cascade.PARAM_PCNN)
                if phase == "param"
                else a.get("aux_pcnn", cascade.AUX_PCNN)
            )
            precision = getattr(trainer.args, "precision", "fp32")
            print(
                f"train {phase}: {rate:.0f} samples/s, batch {batch}, "
                f"threads {torch.get_num_threads()}, {STAGE_NETWORKS[phase]} pcnn {layout}, "
                f"{precision}; {gflops:.1f} GFLOP/s ({100 * gflops / sgemm:.0f} % of sgemm)",
                flush=True,
            )
            if args.profile:
                from torch.profiler import profile

                with profile() as prof:
                    for s in range(min(args.steps, 20)):
                        step(s)
                print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=20))


if __name__ == "__main__":
    main()
