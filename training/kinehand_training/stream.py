"""Fresh training frames straight from the renderer (`kinehand data stream`), in blocks.

`train.py --data "stream:OPTIONS"` trains on frames that `kinehand data stream OPTIONS`
renders while it trains, instead of stored shards: frame i of a phase is a hand of its own
(subject i % 1000 of seed base + i / 1000, cli/src/commands/data/stream.rs), pre-processed
and pooled as the service pools a crop. OPTIONS are that command's (e.g. `--background
--population all --max-tilt-deg 75`); the trainer adds the seeds and the range.

Frames come in blocks of `block` frames; each block is seen `reuse` times (passes over it in
an order of its own), so no frame is seen more than `reuse` times and a block serves
`reuse · block / batch` steps. Step n of a phase takes block n // that, so a run that resumes
at step n renders that block again and repeats the same batches; the next block renders in a
thread of its own while the current one trains. Phase p draws from base seed
`base + p · PHASE_SEEDS` (phases never share a hand).
"""

import os
import shlex
import subprocess
import threading
from pathlib import Path

import numpy as np
import torch

PREFIX = "stream:"
MAGIC = b"KHSTREAM"
FORMAT_VERSION = 1
HEADER_BYTES = 32
# seeds per phase: 500 000 seeds × 1000 hands, and every id (seed·1000 + k) within i32
PHASE_SEEDS = 500_000
# the frames the training statistics (scale reference, mean shape) come from
STATS_FRAMES = 4096
ROOT = Path(__file__).resolve().parent.parent.parent


def is_stream(data: str) -> bool:
    return str(data).startswith(PREFIX)


def binary() -> Path:
    return Path(os.environ.get("KINEHAND_BIN", ROOT / "target" / "release" / "kinehand"))


def record_dtype(crop_px: int) -> np.dtype:
    """One record of the stream (cli/src/commands/data/stream.rs's table)."""
    fields = [
        ("index", "<u8"),
        ("subject", "<i4"),
        ("has_params", "<u4"),
        ("joints", "<f4", (21, 3)),
        ("params", "<f4", (61,)),
        ("half", "<f4", (88, 88)),
        ("quarter", "<f4", (44, 44)),
    ]
    if crop_px:
        fields.append(("crop", "<f4", (crop_px, crop_px)))
    return np.dtype(fields)


def read_frames(
    options: str,
    base_seed: int,
    start: int,
    count: int,
    crops: bool = False,
    threads: int | None = 1,
) -> np.ndarray:
    """Frames [start, start + count) of base seed `base_seed`: a structured array of
    `record_dtype`."""
    cmd = [str(binary()), "data", "stream", "--base-seed", str(base_seed)]
    cmd += ["--start", str(start), "--count", str(count), *shlex.split(options)]
    if crops:
        cmd.append("--crops")
    if threads:
        cmd += ["--threads", str(threads)]
    if not binary().exists():
        raise FileNotFoundError(
            f"{binary()} is missing: build it (cargo build --release -p kinehand) "
            "or set KINEHAND_BIN"
        )
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE) as proc:
        header = proc.stdout.read(HEADER_BYTES)
        if len(header) != HEADER_BYTES or header[:8] != MAGIC:
            err = proc.stderr.read().decode(errors="replace").strip()
            raise RuntimeError(f"`{' '.join(cmd)}` gave no stream: {err}")
        version, rec_bytes, half_px, quarter_px, crop_px, _ = np.frombuffer(header[8:], "<u4")
        if version != FORMAT_VERSION or (half_px, quarter_px) != (88, 44):
            raise RuntimeError(
                f"stream format {version} ({half_px}/{quarter_px} px) is not this reader's"
            )
        dtype = record_dtype(int(crop_px))
        if dtype.itemsize != rec_bytes:
            raise RuntimeError(
                f"stream records of {rec_bytes} bytes, this reader's {dtype.itemsize}"
            )
        out = np.empty(count, dtype)
        view = memoryview(out).cast("B")
        got = 0
        while got < len(view):
            n = proc.stdout.readinto(view[got:])
            if not n:
                break
            got += n
        err = proc.stderr.read().decode(errors="replace").strip()
        if proc.wait() != 0 or got != len(view):
            raise RuntimeError(f"`{' '.join(cmd)}` stopped after {got // rec_bytes} frames: {err}")
    if not np.array_equal(out["index"], np.arange(start, start + count, dtype=np.uint64)):
        raise RuntimeError("the stream's frames are not the ones asked for")
    return out


class Block:
    """One block of frames, as the trainer samples them (the pooled crops as float16)."""

    def __init__(self, frames: np.ndarray):
        self.half = torch.from_numpy(frames["half"]).half().unsqueeze(1)  # (M, 1, 88, 88)
        self.quarter = torch.from_numpy(frames["quarter"]).half().unsqueeze(1)  # (M, 1, 44, 44)
        self.joints = torch.from_numpy(frames["joints"].copy())  # (M, 21, 3)
        self.subject = torch.from_numpy(frames["subject"].copy())  # (M,)


class StreamSource:
    """The frames of one phase: blocks rendered on demand, the next one ahead."""

    def __init__(
        self,
        options: str,
        base_seed: int,
        block: int,
        reuse: int,
        batch: int,
        seed: int,
        threads: int | None,
        part: tuple[int, int] = (0, 1),
    ):
        """`part` (rank r of W processes): this process renders the r-th W-th of every block
        and draws its W-th of every batch from it."""
        rank, world = part
        if block % batch or batch % world or (block // world) % (batch // world):
            raise ValueError(
                f"--stream-block {block} must be a multiple of --batch {batch}, and both of the "
                f"{world} processes' shares"
            )
        self.options, self.base_seed = options, base_seed
        self.first = rank * block // world  # this process's first frame within a block
        self.full_block = block
        block, batch = block // world, batch // world
        self.block, self.reuse, self.batch, self.seed = block, reuse, batch, seed
        self.rank = rank
        self.threads = threads
        self.steps_per_block = reuse * block // batch
        self._current: tuple[int, Block] | None = None
        self._ahead: tuple[int, threading.Thread, list] | None = None

    def _render(self, k: int) -> Block:
        start = k * self.full_block + self.first
        return Block(
            read_frames(self.options, self.base_seed, start, self.block, False, self.threads)
        )

    def _start(self, k: int) -> None:
        box: list = []

        def work() -> None:
            try:
                box.append(self._render(k))
            except BaseException as e:  # handed to the trainer's thread
                box.append(e)

        t = threading.Thread(target=work, name=f"stream-block-{k}", daemon=True)
        t.start()
        self._ahead = (k, t, box)

    def block_of(self, k: int) -> Block:
        if self._current is not None and self._current[0] == k:
            return self._current[1]
        if self._ahead is not None and self._ahead[0] == k:
            _, t, box = self._ahead
            t.join()
            self._ahead = None
            if isinstance(box[0], BaseException):
                raise box[0]
            block = box[0]
        else:
            block = self._render(k)
        self._current = (k, block)
        self._start(k + 1)
        return block

    def draw(self, step: int) -> tuple[Block, torch.Tensor]:
        """The block and the frame indices of batch `step`."""
        k, within = divmod(step, self.steps_per_block)
        per_pass = self.block // self.batch
        p, j = divmod(within, per_pass)
        gen = torch.Generator().manual_seed(
            (self.seed * 1_000_003 + self.base_seed * 7_919 + k * 104_729 + p * 31 + self.rank)
            % (1 << 62)
        )
        order = torch.randperm(self.block, generator=gen)
        return self.block_of(k), order[j * self.batch : (j + 1) * self.batch]

    def frames_seen(self, steps: int) -> int:
        """Distinct frames that `steps` steps drew from (all processes')."""
        return (-(-steps // self.steps_per_block)) * self.full_block
