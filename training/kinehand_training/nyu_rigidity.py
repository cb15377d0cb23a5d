"""How rigid is the palm of the NYU labels? A check behind docs/HAND_MODEL.md.

In the frame of the wrist pair and the palm centre (three label points that keep their
distances to 0.03 mm), a joint that hangs from a rigid palm on a fixed bone length moves on a
sphere. This fits a sphere to the points of each finger's `.R` (near the PIP) and the thumb's
R1/R2 per subject and prints how far the points stay off it.

    python -m kinehand_training.nyu_rigidity --labels ../shared/data/nyu/test_labels_uvd.txt
"""

import argparse

import numpy as np

NAMES = (
    "Pinky.T Pinky.R Ring.T Ring.R Mid.T Mid.R Index.T Index.R Thumb.T Thumb.R2 Thumb.R1".split()
)
SUBJECTS = ((0, 2440), (2440, 8252))


def load_xyz(path: str) -> np.ndarray:
    uvd = np.loadtxt(path).reshape(-1, 14, 3)  # (F, 14, 3)
    u, v, d = uvd[..., 0], uvd[..., 1], uvd[..., 2]
    return np.stack([(u - 320) * d / 588.03, (v - 240) * d / 587.07, d], -1)  # y down


def palm_frame(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    origin = (s[:, 11] + s[:, 12]) / 2  # (F, 3) wrist midpoint
    ex = s[:, 13] - origin
    ex /= np.linalg.norm(ex, axis=-1, keepdims=True)
    ey = s[:, 12] - s[:, 11]
    ey -= (ey * ex).sum(-1, keepdims=True) * ex
    ey /= np.linalg.norm(ey, axis=-1, keepdims=True)
    return origin, np.stack([ex, ey, np.cross(ex, ey)], -1)  # (F, 3), (F, 3, 3) columns


def sphere_fit(p: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    # |p - c|² = r²  ⇔  2 p·c + (r² − |c|²) = |p|²
    a = np.c_[2 * p, np.ones(len(p))]
    sol, *_ = np.linalg.lstsq(a, (p**2).sum(1), rcond=None)
    c = sol[:3]
    r = float(np.sqrt(sol[3] + c @ c))
    return c, r, np.linalg.norm(p - c, axis=1) - r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--labels", required=True)
    args = ap.parse_args()
    xyz = load_xyz(args.labels)
    for a, b in SUBJECTS:
        s = xyz[a:b]
        origin, rot = palm_frame(s)
        print(f"frames {a}..{b}")
        for i in (1, 3, 5, 7, 10, 9):
            local = np.einsum("fji,fj->fi", rot, s[:, i] - origin)  # (F, 3)
            c, r, res = sphere_fit(local)
            print(
                f"  {NAMES[i]:9s} centre {np.round(c, 1)} radius {r:5.1f} mm, "
                f"off the sphere: mean {np.abs(res).mean():.2f} mm, rms {res.std():.2f} mm"
            )


if __name__ == "__main__":
    main()
