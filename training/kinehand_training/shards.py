"""Reading the `.npy` training shards that `kinehand data synth` / `data prepare` write
(format: data/src/shards.rs)."""

import json
import re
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


def load(root: str | Path, limit: int | None = None) -> ShardSet:
    """Load every shard of `root` (at most `limit` samples)."""
    root = Path(root)
    indices = shard_indices(root)
    if not indices:
        raise FileNotFoundError(f"{root}: no shard_NNNNN_images.npy files")
    parts: dict[str, list[np.ndarray]] = {a: [] for a in ARRAYS}
    total = 0
    for i in indices:
        arrays = {a: np.load(root / f"shard_{i:05d}_{a}.npy") for a in ARRAYS}
        n = arrays["images"].shape[0]
        for a, v in arrays.items():
            if v.shape[0] != n:
                raise ValueError(f"{root}: shard {i} array {a} has {v.shape[0]} rows, not {n}")
        take = n if limit is None else min(n, limit - total)
        for a, v in arrays.items():
            # float16 per shard: the whole set never sits in memory as float32
            parts[a].append(v[:take].astype(np.float16) if a == "images" else v[:take])
        total += take
        if limit is not None and total >= limit:
            break
    manifest = {}
    for name in ("synth.json", "prepare.json"):
        if (root / name).exists():
            manifest = json.loads((root / name).read_text())
    cat = {a: np.concatenate(v) for a, v in parts.items()}
    return ShardSet(
        images=torch.from_numpy(cat["images"]),
        joints=torch.from_numpy(cat["joints_cube"].astype(np.float32)),
        subject=torch.from_numpy(cat["subject"].astype(np.int32)),
        params=torch.from_numpy(cat["params"].astype(np.float32)),
        has_params=torch.from_numpy(cat["has_params"].astype(bool)),
        manifest=manifest,
    )
