"""The trainer's native windows (training/kernels) are geometry.warp's to float rounding."""

import os

import pytest
import torch

from kinehand_training import geometry as g
from kinehand_training import kernels

if not kernels.available():
    if os.environ.get("KINEHAND_REQUIRE_BINARIES"):
        raise RuntimeError(f"{kernels.library_path()} is missing (scripts/test.sh builds it)")
    pytest.skip(f"{kernels.library_path()} is missing", allow_module_level=True)


@pytest.mark.parametrize("n, px", [(88, 64), (44, 32), (44, 44)])
def test_native_windows_are_the_torch_warp_to_float_rounding(n, px):
    gen = torch.Generator().manual_seed(n + px)
    B = 16
    src = torch.rand(B, 1, n, n, generator=gen) * 1.6 - 0.8
    src[torch.rand(B, 1, n, n, generator=gen) < 0.3] = 1.0  # background
    src[0] = 1.0  # nothing measured
    a, beta, tau = g.sample_augmentation(B, gen)
    t = 20.0 * torch.randn(B, 3, generator=gen)
    t[1, 0] = 400.0  # the window wholly outside the source
    alpha = torch.randn(B, generator=gen)
    s = 1.0 + 0.1 * torch.randn(B, generator=gen)
    theta = g.compose(g.augmentation_theta(a, beta, tau), g.normalize_theta(t, alpha, s))
    offset = (t[:, 2] - tau[:, 2]) / (a * g.HALF_MM)
    native = kernels.sample(src, theta, px, s / a, offset)
    ref = g.warp(src, theta, px, s / a, offset, out_gain=False)
    assert native.shape == ref.shape == (B, 1, px, px)
    assert float((native - ref).abs().max()) < 1e-5
    assert bool((native[0] == 1.0).all()) and bool((native[1] == 1.0).all())


def test_bad_arguments_are_refused_not_a_crash():
    src = torch.zeros(2, 1, 8, 8)
    theta = torch.zeros(2, 2, 3)
    with pytest.raises(ValueError, match="refused"):
        kernels.sample(src, theta, 300, torch.ones(2), torch.zeros(2))
    with pytest.raises(AssertionError):
        kernels.sample(src, torch.zeros(3, 2, 3), 8, torch.ones(2), torch.zeros(2))
