"""The trainer's native window sampling (`training/kernels`, a Rust library over a C ABI).

`sample(source, theta, px, gain, offset)` is `geometry.warp(source, theta, px, gain, offset,
out_gain=False)` in one pass per window, through the sampler the service runs
(`kinehand_depth::window::sample_affine`); the two agree to float rounding
(`tests/test_kernels.py`). The library is `$KINEHAND_KERNELS`, else the workspace's
`target/release/libkinehand_train_kernels.so` (`cargo build --release -p
kinehand-train-kernels`; `scripts/train_*.sh` and `scripts/test.sh` build it);
`KINEHAND_KERNELS=off` turns it off. Without it `available()` is false and the trainer
samples through `geometry.warp` (several times slower, the same windows to float rounding).
"""

import ctypes
import os
from pathlib import Path

import torch
from torch import Tensor

ROOT = Path(__file__).resolve().parent.parent.parent
_LIB: ctypes.CDLL | None = None
_TRIED = False


def library_path() -> Path:
    env = os.environ.get("KINEHAND_KERNELS")
    if env:
        return Path(env)
    return ROOT / "target" / "release" / "libkinehand_train_kernels.so"


def _lib() -> ctypes.CDLL | None:
    global _LIB, _TRIED
    if not _TRIED:
        _TRIED = True
        path = library_path()
        if os.environ.get("KINEHAND_KERNELS") != "off" and path.exists():
            lib = ctypes.CDLL(str(path))
            f = lib.kh_train_sample
            f.restype = ctypes.c_int
            ptr, size = ctypes.c_void_p, ctypes.c_size_t
            f.argtypes = [ptr, size, size, ptr, ptr, ptr, size, ptr]
            _LIB = lib
    return _LIB


def available() -> bool:
    return _lib() is not None


def sample(source: Tensor, theta: Tensor, px: int, gain: Tensor, offset: Tensor) -> Tensor:
    """Windows (B, 1, px, px) of `source` (B, 1, n, n) through `theta` (B, 2, 3), depths
    (v - offset) / gain; float32 on the CPU, no gradient."""
    lib = _lib()
    if lib is None:
        raise RuntimeError(f"the trainer's kernels are not built ({library_path()} is missing)")
    B, _, n, n2 = source.shape
    assert n == n2 and source.size(1) == 1, "source must be (B, 1, n, n)"
    assert theta.shape == (B, 2, 3), "theta must be (B, 2, 3)"
    src = source.detach().to(torch.float32).contiguous()
    th = theta.detach().to(torch.float32).contiguous()
    g = gain.detach().to(torch.float32).contiguous()
    o = offset.detach().to(torch.float32).contiguous()
    out = torch.empty(B, 1, px, px, dtype=torch.float32)
    rc = lib.kh_train_sample(
        src.data_ptr(), B, n, th.data_ptr(), o.data_ptr(), g.data_ptr(), px, out.data_ptr()
    )
    if rc != 0:
        raise ValueError(f"kh_train_sample refused its arguments ({rc}): n {n}, px {px}")
    return out
