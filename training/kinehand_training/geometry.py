"""Image geometry of the cascade: the cube image, augmentation and the normalization warps.

The pre-processed image (depth/src/preprocess.rs) is an orthographic view of a cube of edge
E = 300 mm around the COM: pixel column i of N = 176 covers cube x in
[-E/2 + i·E/N, -E/2 + (i+1)·E/N), rows likewise y (down), and its value is z / (E/2), +1 where
nothing was measured. In normalized image coordinates (u, v) = (x, y) / (E/2) the pixel centres
are exactly those of `grid_sample(..., align_corners=False)`, so every warp here is an affine
map in cube millimetres, with no rounding to pixels:

- augmentation (DESIGN.md §3): j' = a · Rz(β) · j + τ, the image resampled to match;
- normalization (DESIGN.md §4): the normalized frame q = Rz(-α) · (p - t) / s, cropped to the
  ParamNet window of 128 input pixels (218.2 mm), depths re-centred on t_z and scaled by 1/s.

Every warp samples the source once with the composed transform (crop, rotation, scaling), so
a cascade of three warps blurs no more than one. The networks see the 128-pixel window at
`crop_px` (64 by default: half the input resolution, 3.4 mm per pixel, sampled from the input
average-pooled by the same factor), a CPU-throughput choice written down in docs/TRAINING.md.
"""

import math

import torch
import torch.nn.functional as F
from torch import Tensor

CUBE_EDGE_MM = 300.0
HALF_MM = CUBE_EDGE_MM / 2.0
INPUT_PX = 176
PIXEL_MM = CUBE_EDGE_MM / INPUT_PX
WINDOW_INPUT_PX = 128  # the paper's re-crop, in input pixels
WINDOW_MM = WINDOW_INPUT_PX * PIXEL_MM  # 218.18 mm
BACKGROUND = 1.0

# joint indices (HANDS 2017 order)
W, MMCP, MTIP = 0, 3, 14
# the 20 bones of the hand scale s: wrist to the five MCPs, then three per digit
BONES = [(0, 1 + i) for i in range(5)] + [
    p
    for f in range(5)
    for p in ((1 + f, 6 + 3 * f), (6 + 3 * f, 7 + 3 * f), (7 + 3 * f, 8 + 3 * f))
]


def bone_sum(joints: Tensor) -> Tensor:
    """Total length of the 20 bones (B, 21, 3) -> (B,), mm."""
    a = torch.tensor([b[0] for b in BONES], device=joints.device)
    b = torch.tensor([b[1] for b in BONES], device=joints.device)
    return (joints[:, a] - joints[:, b]).norm(dim=-1).sum(dim=1)


def transforms_of(joints: Tensor, mean_bone_sum_mm: float) -> tuple[Tensor, Tensor, Tensor]:
    """The ground-truth t (B, 3), α_z (B,) and s (B,) of cube-frame joints (DESIGN.md §2)."""
    t = joints[:, MMCP]
    d = joints[:, MTIP] - joints[:, MMCP]
    alpha = torch.atan2(d[:, 1], d[:, 0])
    s = bone_sum(joints) / mean_bone_sum_mm
    return t, alpha, s


def rot_z(angle: Tensor) -> Tensor:
    """(B,) -> (B, 3, 3) rotations about z (x toward y)."""
    c, s = torch.cos(angle), torch.sin(angle)
    o, i = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack(
        [torch.stack([c, -s, o], 1), torch.stack([s, c, o], 1), torch.stack([o, o, i], 1)], 1
    )


def wrap(angle: Tensor) -> Tensor:
    """Angles to (-π, π]."""
    return torch.atan2(torch.sin(angle), torch.cos(angle))


# -----------------------------------------------------------------------------
# augmentation (training only)


def sample_augmentation(
    batch: int, generator: torch.Generator | None = None
) -> tuple[Tensor, Tensor, Tensor]:
    """DESIGN.md §3: scale a ~ N(1, 0.075) clipped to [0.75, 1.25]; in-plane rotation
    β ~ U(-180°, 180°); translation τ ~ N(0, 4 mm) clipped to ±15 mm per axis."""
    a = (1.0 + 0.075 * torch.randn(batch, generator=generator)).clamp(0.75, 1.25)
    beta = (torch.rand(batch, generator=generator) * 2.0 - 1.0) * math.pi
    tau = (4.0 * torch.randn(batch, 3, generator=generator)).clamp(-15.0, 15.0)
    return a, beta, tau


def augmentation_theta(a: Tensor, beta: Tensor, tau: Tensor) -> Tensor:
    """The `affine_grid` matrix (B, 2, 3) of the augmentation j' = a · Rz(β) · j + τ: output
    (augmented) point p' samples the source at p = Rz(-β)(p' - τ) / a, in input coordinates."""
    B = a.size(0)
    rinv = rot_z(beta)[:, :2, :2].transpose(1, 2)  # Rz(-β), 2×2
    theta = torch.zeros(B, 2, 3, dtype=a.dtype, device=a.device)
    theta[:, :, :2] = rinv / a[:, None, None]
    theta[:, :, 2] = -(rinv @ (tau[:, :2, None] / HALF_MM)).squeeze(-1) / a[:, None]
    return theta


def augment_joints(joints: Tensor, a: Tensor, beta: Tensor, tau: Tensor) -> Tensor:
    """j' = a · Rz(β) · j + τ for joints (B, J, 3)."""
    return a[:, None, None] * (joints @ rot_z(beta).transpose(1, 2)) + tau[:, None, :]


def augment(
    images: Tensor, joints: Tensor, a: Tensor, beta: Tensor, tau: Tensor
) -> tuple[Tensor, Tensor]:
    """Apply j' = a · Rz(β) · j + τ to the joints (B, 21, 3) and the images (B, 1, N, N).

    The image moves with the joints: output point p' samples the input at
    p = Rz(-β)(p' - τ) / a and its depth becomes a · z + τ_z; background stays +1.
    """
    theta = augmentation_theta(a, beta, tau)
    depth = warp(images, theta, images.size(-1), a, tau[:, 2] / HALF_MM, out_gain=True)
    return depth, augment_joints(joints, a, beta, tau)


def compose(outer: Tensor, inner: Tensor) -> Tensor:
    """The `affine_grid` matrix of sampling through `inner`, then `outer` (both (B, 2, 3)):
    output c -> inner(c) -> outer(inner(c)) in the source."""
    lin = outer[:, :, :2] @ inner[:, :, :2]
    off = (outer[:, :, :2] @ inner[:, :, 2:]).squeeze(-1) + outer[:, :, 2]
    return torch.cat([lin, off.unsqueeze(-1)], dim=2)


def sample(source: Tensor, theta: Tensor, size: int, gain: Tensor, offset: Tensor) -> Tensor:
    """`warp(source, theta, size, gain, offset, out_gain=False)`, natively
    (`kernels.sample`, the service's sampler) when the trainer's kernels are built and no
    gradient is asked for."""
    from . import kernels

    on_cpu = source.device.type == "cpu"
    if on_cpu and kernels.available() and not (source.requires_grad or theta.requires_grad):
        return kernels.sample(source, theta, size, gain, offset)
    return warp(source, theta, size, gain, offset, out_gain=False)


def augmented_image(source: Tensor, a: Tensor, beta: Tensor, tau: Tensor) -> Tensor:
    """`augment`'s image, sampled from `source` (B, 1, n, n: the input or its pooling) at the
    source's own size (its depth a·z + τ_z is (z - offset)/gain with gain 1/a)."""
    theta = augmentation_theta(a, beta, tau)
    return sample(source, theta, source.size(-1), 1.0 / a, -tau[:, 2] / (a * HALF_MM))


def augmented_window(
    source: Tensor,
    a: Tensor,
    beta: Tensor,
    tau: Tensor,
    t: Tensor,
    alpha: Tensor,
    s: Tensor,
    crop_px: int,
) -> Tensor:
    """`normalize_window` of the augmented image, sampled from the un-augmented `source` in
    one pass: the window's grid mapped through the augmentation's inverse, and the depth
    mapping z -> (a·z + τ_z - t_z) / s as one gain and offset. The trainer's windows: one
    bilinear sampling of a pooled crop, as the service's are, instead of a full-resolution
    warp, a pooling and a second sampling."""
    theta = compose(augmentation_theta(a, beta, tau), normalize_theta(t, alpha, s))
    offset = (t[:, 2] - tau[:, 2]) / (a * HALF_MM)
    return sample(source, theta, crop_px, s / a, offset)


# -----------------------------------------------------------------------------
# the warps


def affine_grid(theta: Tensor, size: int) -> Tensor:
    """`F.affine_grid(theta, [B, 1, size, size], align_corners=False)` (to float rounding) as
    one broadcast sum of a per-column and a per-row term: on CPU about three times faster
    than affine_grid's batched matrix product over every grid point."""
    xs = (torch.arange(size, dtype=theta.dtype, device=theta.device) * 2 + 1) / size - 1
    col = xs[None, :, None] * theta[:, None, :, 0]  # (B, W, 2)
    row = xs[None, :, None] * theta[:, None, :, 1] + theta[:, None, :, 2]  # (B, H, 2)
    return row[:, :, None, :] + col[:, None, :, :]


def warp(
    images: Tensor, theta: Tensor, size: int, gain: Tensor, offset: Tensor, out_gain: bool
) -> Tensor:
    """Resample (B, 1, n, n) images at `affine_grid(theta)` (size × size) and map depths.

    Depth mapping: with out_gain, z' = gain · z + offset (augmentation); otherwise
    z' = (z - offset) / gain (normalization). Background (+1, and everything sampled outside
    the source) stays +1; depths are clipped to [-1, 1]. The input must be (B, 1, n, n).
    """
    B = images.size(0)
    grid = affine_grid(theta, size)
    # Normalized convolution: interpolate the measured depths and the measured-pixel mask
    # separately and divide, so a silhouette pixel never mixes hand depth with the +1 of the
    # background (plain bilinear sampling would put "flying pixels" between hand and +1).
    measured = (images < 1.0 - 1e-3).to(images.dtype)
    both = torch.cat([images * measured, measured], dim=1)
    sampled = F.grid_sample(both, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    weight = sampled[:, 1:2]
    v = sampled[:, 0:1] / weight.clamp(min=1e-6)
    g = gain.view(B, 1, 1, 1)
    o = offset.view(B, 1, 1, 1)
    if out_gain:
        z = g * v + o
    else:
        z = (v - o) / g
    # a pixel is measured where most of what it interpolates was measured
    return torch.where(weight < 0.5, torch.ones_like(z), z.clamp(-1.0, 1.0))


def sum_pool2(x: Tensor) -> Tensor:
    """2×2 block sums (even sizes), from strided views: much faster on CPU than avg_pool2d or
    a reshaped sum."""
    cols = x[:, :, :, 0::2] + x[:, :, :, 1::2]
    return cols[:, :, 0::2] + cols[:, :, 1::2]


def pool_depth(images: Tensor, k: int) -> Tensor:
    """Average-pool (B, 1, n, n) depth images by k ∈ {2, 4} over measured pixels only
    (background +1 where fewer than half of a block's pixels were measured), like `warp`'s
    sampling."""
    measured = (images < 1.0 - 1e-3).to(images.dtype)
    depth, weight = images * measured, measured
    for _ in range(k // 2):
        depth, weight = sum_pool2(depth), sum_pool2(weight)
    z = depth / weight.clamp(min=1e-6)
    return torch.where(weight < 0.5 * k * k, torch.ones_like(z), z)


def normalize_theta(
    t: Tensor, alpha: Tensor, s: Tensor, half_mm: float = HALF_MM, window_mm: float = WINDOW_MM
) -> Tensor:
    """The affine_grid matrix of the normalization window: output coordinate c ∈ [-1, 1]²
    is the normalized-frame point q = (WINDOW_MM / 2) · c, which sits at
    p = s · Rz(α) · q + t in the cube, i.e. at p / HALF_MM in input coordinates."""
    B = t.size(0)
    r = rot_z(alpha)[:, :2, :2]
    theta = torch.zeros(B, 2, 3, dtype=t.dtype, device=t.device)
    theta[:, :, :2] = r * (s * (0.5 * window_mm) / half_mm)[:, None, None]
    theta[:, :, 2] = t[:, :2] / half_mm
    return theta


def normalize_window(
    source: Tensor,
    t: Tensor,
    alpha: Tensor,
    s: Tensor,
    crop_px: int,
    half_mm: float = HALF_MM,
    window_mm: float = WINDOW_MM,
) -> Tensor:
    """The ParamNet window (B, 1, crop_px, crop_px) of `source` (the input image, possibly
    average-pooled) for the estimates t (B, 3) mm, α (B,) rad, s (B,). (The constants are
    arguments because TorchScript does not read module globals.)"""
    theta = normalize_theta(t, alpha, s, half_mm, window_mm)
    return warp(source, theta, crop_px, s, t[:, 2] / half_mm, out_gain=False)


def to_normalized(joints: Tensor, t: Tensor, alpha: Tensor, s: Tensor) -> Tensor:
    """Cube-frame joints (B, J, 3) -> the normalized frame q = Rz(-α)(p - t) / s."""
    r = rot_z(alpha)
    return ((joints - t[:, None, :]) @ r) / s[:, None, None]


def from_normalized(q: Tensor, t: Tensor, alpha: Tensor, s: Tensor) -> Tensor:
    """The paper's back-transform j = Rz(α) · (s · q) + t (the inverse of `to_normalized`)."""
    r = rot_z(alpha)
    return (s[:, None, None] * q) @ r.transpose(1, 2) + t[:, None, :]
