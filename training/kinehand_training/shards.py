"""Reading the `.npy` training shards that `kinehand data synth` / `data prepare` write
(format: data/src/shards.rs)."""

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

ARRAYS = (
    "images",
    "joints_cube",
    "com",
    "r_cam",
    "subject",
    "t",
    "alpha_z",
    "scale",
    "params",
    "has_params",
)


@dataclass
class ShardSet:
    """A whole shard folder in memory: images as float16 (half the memory; the
    pre-processed values lie in [-1, 1], where float16 keeps 11 bits), the rest as stored."""

    images: torch.Tensor  # (N, 176, 176) float16
    joints: torch.Tensor  # (N, 21, 3) float32, cube frame mm
    subject: torch.Tensor  # (N,) int32
    params: torch.Tensor  # (N, 61) float32, NaN rows where unknown
    has_params: torch.Tensor  # (N,) bool
    manifest: dict  # synth.json / prepare.json, if present

    def __len__(self) -> int:
        return self.images.size(0)


def shard_indices(root: Path) -> list[int]:
    pat = re.compile(r"shard_(\d{5})_images\.npy$")
    return sorted(int(m.group(1)) for p in root.iterdir() if (m := pat.match(p.name)))


@dataclass
class PooledSet:
    """A shard folder as the trainer reads it: each crop average-pooled by 2 and by 4 over
    measured pixels (`geometry.pool_depth`, what the cascade's `sources` gives and the
    service computes), float16; the crops themselves are not kept (a few for the export's
    check). The trainer samples every network input from these with the augmentation
    composed into the window (`geometry.augmented_window`)."""

    half: torch.Tensor  # (N, 1, 88, 88) float16
    quarter: torch.Tensor  # (N, 1, 44, 44) float16
    joints: torch.Tensor  # (N, 21, 3) float32, cube frame mm
    subject: torch.Tensor  # (N,) int32
    params: torch.Tensor  # (N, 61) float32
    has_params: torch.Tensor  # (N,) bool
    sample: torch.Tensor  # (≤ 8, 176, 176) float32: the first crops, for the export's check
    manifest: dict

    def __len__(self) -> int:
        return self.half.size(0)


def pooled(images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Crops (B, 176, 176) -> their poolings by 2 and by 4 as float16, (B, 1, 88, 88) and
    (B, 1, 44, 44)."""
    from .geometry import pool_depth

    half = pool_depth(images.float().unsqueeze(1), 2)
    return half.half(), pool_depth(half, 2).half()


def shards_of(root: Path, limit: int | None = None) -> Iterator[dict[str, np.ndarray]]:
    """Each shard's arrays in order (memory-mapped, their rows checked against each other),
    cut so that at most `limit` samples come in all."""
    indices = shard_indices(root)
    if not indices:
        raise FileNotFoundError(f"{root}: no shard_NNNNN_images.npy files")
    total = 0
    for i in indices:
        arrays = {a: np.load(root / f"shard_{i:05d}_{a}.npy", mmap_mode="r") for a in ARRAYS}
        n = arrays["images"].shape[0]
        for a, v in arrays.items():
            if v.shape[0] != n:
                raise ValueError(f"{root}: shard {i} array {a} has {v.shape[0]} rows, not {n}")
        take = n if limit is None else min(n, limit - total)
        yield {a: v[:take] for a, v in arrays.items()}
        total += take
        if limit is not None and total >= limit:
            break


def labels_of(parts: dict[str, list[np.ndarray]]) -> dict[str, torch.Tensor]:
    """The label arrays of a set's shards, joined, as the two sets hold them."""
    cat = {a: np.concatenate(parts[a]) for a in ARRAYS[1:]}
    return {
        "joints": torch.from_numpy(cat["joints_cube"].astype(np.float32)),
        "subject": torch.from_numpy(cat["subject"].astype(np.int32)),
        "params": torch.from_numpy(cat["params"].astype(np.float32)),
        "has_params": torch.from_numpy(cat["has_params"].astype(bool)),
    }


def load_pooled(root: str | Path, limit: int | None = None) -> PooledSet:
    """Load every shard of `root` (at most `limit` samples) pooled, one shard at a time (the
    crops of a whole set never sit in memory)."""
    root = Path(root)
    parts: dict[str, list] = {a: [] for a in ("half", "quarter", *ARRAYS[1:])}
    sample = None
    for arrays in shards_of(root, limit):
        images = torch.from_numpy(np.array(arrays["images"]))
        if sample is None:
            sample = images[:8].float().clone()
        half, quarter = pooled(images)
        parts["half"].append(half)
        parts["quarter"].append(quarter)
        for a in ARRAYS[1:]:
            parts[a].append(np.array(arrays[a]))
    return PooledSet(
        half=torch.cat(parts["half"]),
        quarter=torch.cat(parts["quarter"]),
        **labels_of(parts),
        sample=sample,
        manifest=read_manifest(root),
    )


def read_manifest(root: Path) -> dict:
    """synth.json or prepare.json of a shard folder ({} if neither)."""
    for name in ("synth.json", "prepare.json"):
        if (root / name).exists():
            return json.loads((root / name).read_text())
    return {}


def load(root: str | Path, limit: int | None = None) -> ShardSet:
    """Load every shard of `root` (at most `limit` samples)."""
    root = Path(root)
    parts: dict[str, list[np.ndarray]] = {a: [] for a in ARRAYS}
    for arrays in shards_of(root, limit):
        # float16 per shard: the whole set never sits in memory as float32
        parts["images"].append(arrays["images"].astype(np.float16))
        for a in ARRAYS[1:]:
            parts[a].append(np.array(arrays[a]))
    return ShardSet(
        images=torch.from_numpy(np.concatenate(parts["images"])),
        **labels_of(parts),
        manifest=read_manifest(root),
    )
