"""The PyTorch FKINE twin against the Rust hand model (golden vectors) and its own invariants."""

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from kinehand_training import fkine as fk
from kinehand_training.fkine import FKine, joint_limits, l_constr, l_joint, rodrigues

REPO = Path(__file__).resolve().parents[2]
GOLDEN = REPO / "hand/tests/golden/fkine.json"
RUST_LIMITS = REPO / "hand/src/limits.rs"
TRAINING = Path(__file__).resolve().parents[1]

# bones as (parent, child) joint indices, as hand/src/joints.rs BONES
WRIST_BONES = [(0, 1 + f) for f in range(5)]
FINGER_BONES = [
    pair
    for f in range(5)
    for pair in [(1 + f, 6 + 3 * f), (6 + 3 * f, 7 + 3 * f), (7 + 3 * f, 8 + 3 * f)]
]


@pytest.fixture(scope="module")
def golden() -> dict:
    assert GOLDEN.exists(), f"golden file missing: {GOLDEN}"
    return json.loads(GOLDEN.read_text())


@pytest.fixture(scope="module")
def model() -> FKine:
    return FKine()


def golden_tensors(g: dict, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    params = torch.tensor(g["params"], dtype=torch.float64)  # (N, 61)
    joints = torch.tensor(g["joints"], dtype=torch.float64)  # (N, 21, 3)
    return params.to(dtype), joints


def random_params(gen: torch.Generator, batch: int, margin: float = 0.05) -> torch.Tensor:
    """In-limit random hands, float64 (B, 61): jittered typical shape, random base pose."""
    lam = torch.zeros(batch, fk.N_PARAMS, dtype=torch.float64)
    lam[:, 0:2] = torch.rand(batch, 2, generator=gen, dtype=torch.float64) * 200.0 - 100.0
    lam[:, 2] = torch.rand(batch, generator=gen, dtype=torch.float64) * 400.0 + 300.0
    axis = torch.randn(batch, 3, generator=gen, dtype=torch.float64)
    axis = axis / axis.norm(dim=1, keepdim=True)
    angle = torch.rand(batch, 1, generator=gen, dtype=torch.float64) * 3.0 + 0.1
    lam[:, 3:6] = axis * angle
    shape = torch.tensor(fk.typical_adult_shape(), dtype=torch.float64)  # (30,)
    jitter = 1.0 + 0.16 * (torch.rand(batch, 30, generator=gen, dtype=torch.float64) - 0.5)
    lam[:, 6:36] = shape * jitter
    low, up = joint_limits(torch.float64)
    u = torch.rand(batch, fk.N_ANGLES, generator=gen, dtype=torch.float64)
    lam[:, 36:61] = (low + margin) + u * ((up - margin) - (low + margin))
    return lam


# -----------------------------------------------------------------------------
# (a) the golden vectors of the Rust side


def test_golden_file_layout_and_thumb_constants(golden):
    assert golden["layout_version"] == 1
    assert golden["layout_version"] == fk.LAYOUT_VERSION
    assert golden["thumb_rest_direction_rad"] == fk.THUMB_REST_DIRECTION_RAD
    assert golden["thumb_pronation_rad"] == fk.THUMB_PRONATION_RAD
    assert len(golden["params"]) == len(golden["joints"]) >= 30
    assert all(len(p) == fk.N_PARAMS for p in golden["params"])
    assert all(len(j) == fk.N_JOINTS and all(len(x) == 3 for x in j) for j in golden["joints"])


def test_reproduces_every_golden_vector_in_float64(golden, model):
    params, joints = golden_tensors(golden, torch.float64)
    out = model(params)  # (N, 21, 3)
    assert out.dtype == torch.float64
    err = (out - joints).norm(dim=-1)  # (N, 21) mm
    worst = divmod(int(err.argmax()), fk.N_JOINTS)
    assert err.max().item() < 1e-3, (
        f"max deviation {err.max().item():.3e} mm at hand {worst[0]}, "
        f"joint {fk.JOINT_NAMES[worst[1]]}"
    )


def test_golden_vectors_in_float32(golden, model):
    params, joints = golden_tensors(golden, torch.float32)
    out = model(params)
    assert out.dtype == torch.float32
    err = (out.double() - joints).norm(dim=-1)
    assert err.max().item() < 0.05, f"float32 max deviation {err.max().item():.3e} mm"


# -----------------------------------------------------------------------------
# (b) float32 against float64


def test_float32_agrees_with_float64(model):
    gen = torch.Generator().manual_seed(1)
    lam = random_params(gen, 256)
    lam[:, 36:61] = torch.rand(256, 25, generator=gen, dtype=torch.float64) * 14.0 - 7.0
    out64 = model(lam)
    out32 = model(lam.float())
    assert out32.dtype == torch.float32
    err = (out32.double() - out64).norm(dim=-1)
    assert err.max().item() < 0.05, f"float32 vs float64: {err.max().item():.3e} mm"


# -----------------------------------------------------------------------------
# (c) gradients


def test_l_joint_gradients_are_finite_and_nonzero_for_all_61_parameters(model):
    gen = torch.Generator().manual_seed(2)
    lam = random_params(gen, 1).requires_grad_(True)  # (1, 61)
    target = model(random_params(gen, 1)).detach()  # (1, 21, 3)
    loss = l_joint(model(lam), target)
    loss.backward()
    g = lam.grad[0]  # (61,)
    assert torch.isfinite(g).all(), "non-finite gradient"
    zero = [i for i in range(fk.N_PARAMS) if g[i].item() == 0.0]
    assert not zero, f"zero gradient for parameters {zero}"


def test_gradcheck_fkine_float64(model):
    gen = torch.Generator().manual_seed(3)
    lam = random_params(gen, 2).requires_grad_(True)  # (2, 61)
    assert torch.autograd.gradcheck(model, (lam,), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_gradcheck_at_zero_and_tiny_base_rotation(model):
    gen = torch.Generator().manual_seed(4)
    lam = random_params(gen, 3)
    lam[0, 3:6] = 0.0
    lam[1, 3:6] = torch.tensor([1e-5, -2e-5, 3e-5], dtype=torch.float64)
    lam[2, 3:6] = torch.tensor([6e-4, 5e-4, -4e-4], dtype=torch.float64)  # near the switch
    lam.requires_grad_(True)
    assert torch.autograd.gradcheck(model, (lam,), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_rodrigues_matches_matrix_exp_and_is_smooth_at_zero():
    gen = torch.Generator().manual_seed(5)
    r = torch.randn(64, 3, generator=gen, dtype=torch.float64) * 1.5
    r[0] = 0.0
    r[1] = 1e-7
    expected = torch.linalg.matrix_exp(fk.skew(r))
    assert torch.allclose(rodrigues(r), expected, atol=1e-12)
    z = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    rodrigues(z).sum().backward()
    assert torch.isfinite(z.grad).all(), "NaN gradient at angle 0"


# -----------------------------------------------------------------------------
# (d) rigid bones and the rest pose


def test_bone_lengths_are_preserved_under_random_angles(model):
    gen = torch.Generator().manual_seed(6)
    lam = random_params(gen, 128)
    lam[:, 36:61] = torch.rand(128, 25, generator=gen, dtype=torch.float64) * 14.0 - 7.0
    j = model(lam)  # (B, 21, 3)
    bones = lam[:, 21:36]  # (B, 15)
    for i, (a, b) in enumerate(FINGER_BONES):
        length = (j[:, b] - j[:, a]).norm(dim=-1)
        assert torch.allclose(length, bones[:, i], atol=1e-9), f"bone {a}-{b}"
    rest = lam.clone()
    rest[:, 36:61] = 0.0
    rest[:, 0:6] = 0.0
    j0 = model(rest)
    for a, b in WRIST_BONES:
        l0 = (j0[:, b] - j0[:, a]).norm(dim=-1)
        length = (j[:, b] - j[:, a]).norm(dim=-1)
        assert torch.allclose(length, l0, atol=1e-9), f"bone {a}-{b}"


def test_rest_pose_is_a_flat_open_hand(model):
    lam = torch.zeros(1, fk.N_PARAMS, dtype=torch.float64)
    lam[0, 6:36] = torch.tensor(fk.typical_adult_shape(), dtype=torch.float64)
    j = model(lam)[0]  # (21, 3)
    names = {n: i for i, n in enumerate(fk.JOINT_NAMES)}
    assert torch.equal(j[names["MMCP"]], torch.zeros(3, dtype=torch.float64))
    assert torch.allclose(j[names["W"]], lam[0, 18:21])
    for f, letter in enumerate(fk.FINGERS):
        base = j[names[letter + "MCP"]]
        if letter == "T":
            phi = fk.THUMB_REST_DIRECTION_RAD
            direction = torch.tensor([math.cos(phi), math.sin(phi), 0.0], dtype=torch.float64)
        else:
            direction = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
        along = 0.0
        for k, joint in enumerate(("PIP", "DIP", "TIP")):
            along += lam[0, fk.bone_index(f, k)].item()
            assert torch.allclose(j[names[letter + joint]], base + along * direction, atol=1e-9)


# -----------------------------------------------------------------------------
# (e) TorchScript


def test_scripted_module_matches_eager(golden, model):
    scripted = torch.jit.script(model)
    gen = torch.Generator().manual_seed(7)
    params, _ = golden_tensors(golden, torch.float64)
    lam = torch.cat([params, random_params(gen, 16)])
    for dtype in (torch.float64, torch.float32):
        x = lam.to(dtype)
        assert torch.equal(scripted(x), model(x)), f"scripted != eager in {dtype}"


# -----------------------------------------------------------------------------
# (f) joint limits and L_constr


def test_limits_match_the_rust_table():
    assert len(fk.LIMITS_LOW_RAD) == len(fk.LIMITS_UP_RAD) == fk.N_ANGLES
    assert all(lo < 0.0 < up for lo, up in zip(fk.LIMITS_LOW_RAD, fk.LIMITS_UP_RAD, strict=True))
    if not RUST_LIMITS.exists():
        pytest.skip(f"{RUST_LIMITS} not present")
    rows = re.findall(
        r'lim\(\s*"([^"]+)",\s*(-?[\d.]+),\s*(-?[\d.]+),', RUST_LIMITS.read_text()
    )  # (name, low°, up°) in LIMITS order
    assert [(n, float(lo), float(up)) for n, lo, up in rows] == list(fk.JOINT_LIMITS_DEG)


def test_l_constr_is_zero_inside_the_limits():
    gen = torch.Generator().manual_seed(8)
    low, up = joint_limits(torch.float64)
    angles = random_params(gen, 64, margin=0.0)[:, 36:61]
    assert l_constr(angles, low, up).item() == 0.0
    assert l_constr(torch.zeros(3, 25, dtype=torch.float64), low, up).item() == 0.0
    assert l_constr(torch.stack([low, up]), low, up).item() == 0.0


def test_l_constr_outside_matches_a_hand_computation():
    low, up = joint_limits(torch.float64)
    a = torch.zeros(1, 25, dtype=torch.float64)
    pip = 5 * 1 + 3  # index PIP
    dip = 5 * 4 + 4  # pinky DIP
    a[0, pip] = up[pip] + 0.1
    a[0, dip] = low[dip] - 0.2
    expected = 0.1**2 + 0.2**2
    assert abs(l_constr(a, low, up).item() - expected) < 1e-12
    batch = torch.cat([a, a, torch.zeros(1, 25, dtype=torch.float64)])
    assert abs(l_constr(batch, low, up).item() - 2 * expected) < 1e-12
    # gradient: 2 (θ - bound) outside, 0 inside
    a.requires_grad_(True)
    l_constr(a, low, up).backward()
    grad = torch.zeros(25, dtype=torch.float64)
    grad[pip], grad[dip] = 0.2, -0.4
    assert torch.allclose(a.grad[0], grad, atol=1e-12)


def test_l_joint_is_half_the_squared_distance():
    est = torch.zeros(2, 21, 3, dtype=torch.float64)
    gt = torch.zeros(2, 21, 3, dtype=torch.float64)
    gt[0, 3] = torch.tensor([3.0, 4.0, 0.0], dtype=torch.float64)  # 5 mm
    gt[1, 20, 2] = 2.0  # 2 mm
    assert l_joint(est, gt).item() == pytest.approx(0.5 * (25.0 + 4.0))


# -----------------------------------------------------------------------------
# (g) the export CLI


def test_export_cli_writes_a_loadable_module_matching_eager(tmp_path, golden, model):
    out = tmp_path / "fkine.pt"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(TRAINING), env.get("PYTHONPATH")]))
    proc = subprocess.run(
        [sys.executable, "-m", "kinehand_training.export_fkine", "--out", str(out)],
        cwd=TRAINING,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"export failed:\n{proc.stdout}\n{proc.stderr}"
    assert out.exists() and out.stat().st_size > 0
    extra = {"kinehand.json": ""}
    loaded = torch.jit.load(str(out), _extra_files=extra)
    meta = json.loads(extra["kinehand.json"])
    assert meta["layout_version"] == fk.LAYOUT_VERSION
    params, joints = golden_tensors(golden, torch.float32)
    gen = torch.Generator().manual_seed(9)
    lam = torch.cat([params, random_params(gen, 8).float()])  # (B, 61) float32
    got = loaded(lam)
    assert got.dtype == torch.float32 and got.shape == (lam.size(0), 21, 3)
    assert torch.allclose(got, model(lam), atol=1e-4, rtol=0.0)
    err = (got[: params.size(0)].double() - joints).norm(dim=-1)
    assert err.max().item() < 0.05, f"exported module vs golden: {err.max().item():.3e} mm"
