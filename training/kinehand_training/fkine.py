"""The PyTorch twin of the Rust FKINE (hand/src/fkine.rs): Λ (B, 61) -> 21 joints (B, 21, 3).

Batched, differentiable and TorchScript-scriptable; it computes in the dtype of its input
(float32 or float64). Everything here mirrors the Rust crate `kinehand-hand`:

- parameter layout (hand/src/params.rs, LAYOUT_VERSION 1):
  0..3 base translation b_t (mm, position of MMCP), 3..6 base rotation b_r (axis-angle),
  6..21 base vectors v_T, v_I, v_R, v_P, v_W (mm, hand-base frame; the middle finger has
  none, its MCP is the hand base), 21..36 bone lengths (3 per finger, T, I, M, R, P),
  36..61 angles (5 per finger, T, I, M, R, P, in DH row order);
- DH rows (hand/src/dh.rs): T = Rz(θ + θ0) · Tz(d) · Tx(a) · Rx(α), d = 0 throughout;
  the thumb chain starts rotated by Rz(φ) · Rx(-ψ);
- joint order (hand/src/joints.rs): HANDS 2017, see JOINT_NAMES;
- joint limits (hand/src/limits.rs): LIMITS, see JOINT_LIMITS_DEG.

j = T_BASE(b) · T_VEC,i(v_i) · Π_n T_DH,n(θ_i,n, r_i,n) · (0, 0, 0, 1)ᵀ (paper eq. 5).
"""

import math

import torch
from torch import Tensor, nn

# -----------------------------------------------------------------------------
# layout (hand/src/params.rs, hand/src/joints.rs)

LAYOUT_VERSION = 1
N_PARAMS = 61
N_JOINTS = 21
N_ANGLES = 25
N_FINGERS = 5
N_ROWS = 5  # DH rows per digit

BASE_T = slice(0, 3)
BASE_R = slice(3, 6)
VECTORS = slice(6, 21)
BONES = slice(21, 36)
ANGLES = slice(36, 61)

FINGERS = ("T", "I", "M", "R", "P")
JOINT_NAMES = (
    "W", "TMCP", "IMCP", "MMCP", "RMCP", "PMCP",
    "TPIP", "TDIP", "TTIP", "IPIP", "IDIP", "ITIP", "MPIP", "MDIP", "MTIP",
    "RPIP", "RDIP", "RTIP", "PPIP", "PDIP", "PTIP",
)  # fmt: skip

# slot of each finger's base vector among the five vectors (T, I, R, P, W); None: at MMCP
VECTOR_SLOT = (0, 1, None, 2, 3)
WRIST_VECTOR_SLOT = 4


def vector_index(slot: int) -> int:
    """Index in Λ of the first coordinate of base vector `slot` (0..5)."""
    return VECTORS.start + 3 * slot


def bone_index(finger: int, k: int) -> int:
    """Index in Λ of bone `k` (0..3, proximal to distal) of `finger` (0..5, T I M R P)."""
    return BONES.start + 3 * finger + k


def angle_index(finger: int, n: int) -> int:
    """Index in Λ of angle `n` (0..5, DH order) of `finger` (0..5, T I M R P)."""
    return ANGLES.start + 5 * finger + n


# -----------------------------------------------------------------------------
# DH tables (hand/src/dh.rs)

THUMB_REST_DIRECTION_RAD = 50.0 * math.pi / 180.0  # φ, from +x toward +y in the palm plane
THUMB_PRONATION_RAD = 60.0 * math.pi / 180.0  # ψ, about the rest direction
HALF_PI = math.pi / 2

# one row: (θ0, α, bone) with bone = which of the finger's three bone lengths is `a` (None: 0)
FINGER_ROWS = (
    (-HALF_PI, -HALF_PI, None),  # MCP abduction
    (-HALF_PI, HALF_PI, None),  # MCP twist
    (HALF_PI, 0.0, 0),  # MCP flexion -> PIP
    (0.0, 0.0, 1),  # PIP flexion -> DIP
    (0.0, 0.0, 2),  # DIP flexion -> TIP
)
THUMB_ROWS = (
    (0.0, -HALF_PI, None),  # CMC abduction (in plane)
    (0.0, HALF_PI, 0),  # CMC flexion -> TPIP (anatomical MCP)
    (0.0, -HALF_PI, None),  # MCP abduction
    (0.0, 0.0, 1),  # MCP flexion -> TDIP (IP joint)
    (0.0, 0.0, 2),  # IP flexion -> TTIP
)
# rows after which PIP, DIP and TIP are reached
FINGER_JOINT_ROWS = (2, 3, 4)
THUMB_JOINT_ROWS = (1, 3, 4)


def _rot_z(a: float) -> list[list[float]]:
    c, s = math.cos(a), math.sin(a)
    return [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]


def _rot_x(a: float) -> list[list[float]]:
    c, s = math.cos(a), math.sin(a)
    return [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]


def thumb_base_rotation(direction_rad: float, pronation_rad: float) -> Tensor:
    """Rz(φ) · Rx(-ψ), float64 (3, 3)."""
    rz = torch.tensor(_rot_z(direction_rad), dtype=torch.float64)
    rx = torch.tensor(_rot_x(-pronation_rad), dtype=torch.float64)
    return rz @ rx


# -----------------------------------------------------------------------------
# joint limits (hand/src/limits.rs LIMITS, Λ angle order, degrees)

JOINT_LIMITS_DEG = (
    ("T CMC abduction", -40.0, 40.0),
    ("T CMC flexion", -30.0, 60.0),
    ("T MCP abduction", -20.0, 20.0),
    ("T MCP flexion", -20.0, 70.0),
    ("T IP flexion", -20.0, 90.0),
    ("I MCP abduction", -20.0, 25.0),
    ("I MCP twist", -20.0, 20.0),
    ("I MCP flexion", -30.0, 92.0),
    ("I PIP flexion", -6.0, 115.0),
    ("I DIP flexion", -6.0, 100.0),
    ("M MCP abduction", -20.0, 20.0),
    ("M MCP twist", -20.0, 20.0),
    ("M MCP flexion", -30.0, 92.0),
    ("M PIP flexion", -6.0, 115.0),
    ("M DIP flexion", -6.0, 100.0),
    ("R MCP abduction", -25.0, 15.0),
    ("R MCP twist", -20.0, 20.0),
    ("R MCP flexion", -30.0, 92.0),
    ("R PIP flexion", -6.0, 115.0),
    ("R DIP flexion", -6.0, 100.0),
    ("P MCP abduction", -35.0, 15.0),
    ("P MCP twist", -20.0, 20.0),
    ("P MCP flexion", -30.0, 92.0),
    ("P PIP flexion", -6.0, 115.0),
    ("P DIP flexion", -6.0, 100.0),
)
# same arithmetic as the Rust `deg` (d * π / 180), so the radians agree to the bit
LIMITS_LOW_RAD = tuple(lo * math.pi / 180.0 for _, lo, _ in JOINT_LIMITS_DEG)
LIMITS_UP_RAD = tuple(up * math.pi / 180.0 for _, _, up in JOINT_LIMITS_DEG)
assert len(JOINT_LIMITS_DEG) == N_ANGLES, "one limit per angle"


def joint_limits(
    dtype: torch.dtype = torch.float32, device: torch.device | None = None
) -> tuple[Tensor, Tensor]:
    """The 25 lower and upper angle limits (rad), each (25,)."""
    low = torch.tensor(LIMITS_LOW_RAD, dtype=torch.float64, device=device).to(dtype)
    up = torch.tensor(LIMITS_UP_RAD, dtype=torch.float64, device=device).to(dtype)
    return low, up


def typical_adult_shape() -> list[float]:
    """Λ[6..36] of a medium adult hand (hand/src/params.rs HandShape::typical_adult), mm."""
    vectors = [
        [-62.0, 28.0, -12.0],  # thumb CMC
        [-3.0, 22.0, 0.0],  # index MCP
        [-5.0, -20.0, 0.0],  # ring MCP
        [-14.0, -38.0, 0.0],  # pinky MCP
        [-85.0, 0.0, 0.0],  # wrist
    ]
    bones = [
        [44.0, 32.0, 28.0],  # thumb: metacarpal, proximal, distal phalanx (to tip)
        [42.0, 25.0, 22.0],
        [46.0, 29.0, 24.0],
        [43.0, 28.0, 24.0],
        [34.0, 20.0, 21.0],
    ]
    return [x for v in vectors for x in v] + [x for b in bones for x in b]


# -----------------------------------------------------------------------------
# losses


def l_constr(angles: Tensor, low: Tensor, up: Tensor) -> Tensor:
    """L_constr (paper eq. 6), summed over the batch: ||min(θ-low, 0)||² + ||max(θ-up, 0)||².

    angles (B, 25), low and up (25,), radians; returns a scalar (rad²).
    """
    assert angles.dim() == 2 and angles.size(1) == N_ANGLES, "angles must be (B, 25)"
    assert low.shape == (N_ANGLES,) and up.shape == (N_ANGLES,), "limits must be (25,)"
    below = torch.clamp(angles - low, max=0.0)  # (B, 25)
    above = torch.clamp(angles - up, min=0.0)  # (B, 25)
    return (below * below).sum() + (above * above).sum()


def l_joint(est: Tensor, gt: Tensor) -> Tensor:
    """0.5 · Σ_batch Σ_joints ||est - gt||² (mm²); est and gt (B, 21, 3)."""
    assert est.shape == gt.shape, "estimate and ground truth must have the same shape"
    assert est.dim() == 3 and est.size(2) == 3, "joints must be (B, J, 3)"
    d = est - gt  # (B, 21, 3)
    return 0.5 * (d * d).sum()


# -----------------------------------------------------------------------------
# forward kinematics


def skew(v: Tensor) -> Tensor:
    """The cross-product matrix [v]x of v (B, 3) -> (B, 3, 3)."""
    x, y, z = v[:, 0], v[:, 1], v[:, 2]  # (B,)
    o = torch.zeros_like(x)
    rows = [
        torch.stack([o, -z, y], dim=1),
        torch.stack([z, o, -x], dim=1),
        torch.stack([-y, x, o], dim=1),
    ]
    return torch.stack(rows, dim=1)  # (B, 3, 3)


def rodrigues(r: Tensor) -> Tensor:
    """Axis-angle r (B, 3) -> rotation matrix (B, 3, 3): I + A [r]x + B [r]x².

    A = sin θ / θ and B = (1 - cos θ) / θ² = 2 sin²(θ/2) / θ² switch to their Taylor series
    near θ = 0, and the square root only ever sees a safe value, so both the value and the
    gradient stay finite (the gradient at r = 0 is exactly d[r]x / dr).
    """
    assert r.dim() == 2 and r.size(1) == 3, "axis-angle must be (B, 3)"
    theta2 = (r * r).sum(dim=1)  # (B,)
    small = theta2 < 1e-6
    theta = torch.sqrt(torch.where(small, torch.ones_like(theta2), theta2))  # (B,)
    half_sin = torch.sin(0.5 * theta)
    a = torch.where(small, 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0, torch.sin(theta) / theta)
    b = torch.where(
        small,
        0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0,
        2.0 * half_sin * half_sin / torch.where(small, torch.ones_like(theta2), theta2),
    )
    k = skew(r)  # (B, 3, 3)
    eye = torch.eye(3, dtype=r.dtype, device=r.device).unsqueeze(0)  # (1, 3, 3)
    return eye + a[:, None, None] * k + b[:, None, None] * (k @ k)  # (B, 3, 3)


class FKine(nn.Module):
    """Λ (B, 61) -> joints (B, 21, 3), mm, HANDS 2017 order.

    All five digits run through their DH rows together: row n of every digit at once.
    The constants are float64 buffers, cast to the input's dtype and device per call.
    """

    def __init__(
        self,
        thumb_direction_rad: float = THUMB_REST_DIRECTION_RAD,
        thumb_pronation_rad: float = THUMB_PRONATION_RAD,
    ):
        super().__init__()
        self.thumb_direction_rad = thumb_direction_rad
        self.thumb_pronation_rad = thumb_pronation_rad
        tables = [THUMB_ROWS] + [FINGER_ROWS] * 4
        joint_rows = [THUMB_JOINT_ROWS] + [FINGER_JOINT_ROWS] * 4
        theta0 = torch.tensor([[r[0] for r in t] for t in tables], dtype=torch.float64)
        alpha = torch.tensor([[r[1] for r in t] for t in tables], dtype=torch.float64)
        # one-hot: which bone length is row n's `a` (all zero: a = 0)
        bone_select = torch.zeros(N_FINGERS, N_ROWS, 3, dtype=torch.float64)
        for f, t in enumerate(tables):
            for n, (_, _, bone) in enumerate(t):
                if bone is not None:
                    bone_select[f, n, bone] = 1.0
        base_rot = torch.eye(3, dtype=torch.float64).repeat(N_FINGERS, 1, 1)
        base_rot[0] = thumb_base_rotation(thumb_direction_rad, thumb_pronation_rad)
        # one-hot: which of the five base vectors (T, I, R, P, W) each digit starts at
        vector_select = torch.zeros(N_FINGERS, 5, dtype=torch.float64)
        for f, slot in enumerate(VECTOR_SLOT):
            if slot is not None:
                vector_select[f, slot] = 1.0
        self.register_buffer("cos_offset", torch.cos(theta0))  # (5, 5)
        self.register_buffer("sin_offset", torch.sin(theta0))  # (5, 5)
        self.register_buffer("cos_alpha", torch.cos(alpha))  # (5, 5)
        self.register_buffer("sin_alpha", torch.sin(alpha))  # (5, 5)
        self.register_buffer("bone_select", bone_select)  # (5, 5, 3)
        self.register_buffer("base_rotation", base_rot)  # (5, 3, 3)
        self.register_buffer("vector_select", vector_select)  # (5, 5)
        self.register_buffer("joint_rows", torch.tensor(joint_rows, dtype=torch.long))  # (5, 3)

    def _c(self, buf: Tensor, like: Tensor) -> Tensor:
        """A float64 constant buffer in the dtype and on the device of `like`."""
        return buf.to(device=like.device, dtype=like.dtype)

    def forward(self, lam: Tensor) -> Tensor:
        # sizes are literals here (TorchScript does not close over module globals):
        # 61 parameters, 5 digits, 5 DH rows per digit, 3 chain joints per digit
        assert lam.dim() == 2 and lam.size(1) == 61, "FKINE: Λ must be (B, 61)"
        assert lam.is_floating_point(), "FKINE: Λ must be float32 or float64"
        B = lam.size(0)
        t = lam[:, 0:3]  # (B, 3)
        rb = rodrigues(lam[:, 3:6])  # (B, 3, 3)
        vectors = lam[:, 6:21].reshape(B, 5, 3)  # (B, 5, 3) v_T, v_I, v_R, v_P, v_W
        bones = lam[:, 21:36].reshape(B, 5, 3)  # (B, 5, 3) per digit, proximal to distal
        angles = lam[:, 36:61].reshape(B, 5, 5)  # (B, 5 digits, 5 rows)

        # the wrist and the five digit bases, moved to the camera by the base pose
        wrist = t + (rb @ vectors[:, 4].unsqueeze(-1)).squeeze(-1)  # (B, 3)
        v = self._c(self.vector_select, lam) @ vectors  # (5, 5) @ (B, 5, 3) -> (B, 5, 3)
        rb5 = rb.unsqueeze(1)  # (B, 1, 3, 3)
        pos = t.unsqueeze(1) + (rb5 @ v.unsqueeze(-1)).squeeze(-1)  # (B, 5, 3)
        digit_bases = pos  # (B, 5, 3) TMCP, IMCP, MMCP, RMCP, PMCP
        rot = rb5 @ self._c(self.base_rotation, lam).unsqueeze(0)  # (B, 5, 3, 3)

        # the DH rows, row n of all five digits at once
        sel = self._c(self.bone_select, lam).unsqueeze(0)  # (1, 5, 5, 3)
        a_len = (bones.unsqueeze(2) * sel).sum(-1)  # (B, 5, 5) `a` of every row
        cos_off, sin_off = self._c(self.cos_offset, lam), self._c(self.sin_offset, lam)  # (5, 5)
        cos_al, sin_al = self._c(self.cos_alpha, lam), self._c(self.sin_alpha, lam)  # (5, 5)
        history: list[Tensor] = []
        for n in range(5):
            x, y, z = rot[..., 0], rot[..., 1], rot[..., 2]  # (B, 5, 3) frame axes
            st, ct = torch.sin(angles[:, :, n]), torch.cos(angles[:, :, n])  # (B, 5)
            c = (ct * cos_off[:, n] - st * sin_off[:, n]).unsqueeze(-1)  # (B, 5, 1) cos(θ+θ0)
            s = (st * cos_off[:, n] + ct * sin_off[:, n]).unsqueeze(-1)  # (B, 5, 1) sin(θ+θ0)
            a0 = x * c + y * s  # (B, 5, 3) x after Rz(θ+θ0)
            a1 = y * c - x * s  # (B, 5, 3) y after Rz(θ+θ0)
            pos = pos + a0 * a_len[:, :, n].unsqueeze(-1)  # (B, 5, 3) Tx(a); d = 0
            ca = cos_al[:, n].view(1, 5, 1)
            sa = sin_al[:, n].view(1, 5, 1)
            r1 = a1 * ca + z * sa  # (B, 5, 3) y after Rx(α)
            r2 = z * ca - a1 * sa  # (B, 5, 3) z after Rx(α)
            rot = torch.stack([a0, r1, r2], dim=-1)  # (B, 5, 3, 3)
            history.append(pos)
        hist = torch.stack(history, dim=2)  # (B, 5 digits, 5 rows, 3)

        # PIP, DIP, TIP: the origins after each digit's joint rows
        idx = self.joint_rows.to(lam.device).view(1, 5, 3, 1).expand(B, 5, 3, 3)
        chain = torch.gather(hist, 2, idx).reshape(B, 15, 3)  # (B, 15, 3)

        return torch.cat([wrist.unsqueeze(1), digit_bases, chain], dim=1)  # (B, 21, 3)


_DEFAULT: FKine | None = None


def fkine(lam: Tensor) -> Tensor:
    """Λ (B, 61) -> joints (B, 21, 3) with the default kinehand model."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = FKine()
    return _DEFAULT(lam)
