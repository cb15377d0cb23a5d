"""An untrained cascade (seeded random weights) exported exactly as training exports one, with
a reference file of inputs and the eager model's outputs, for the Rust estimator's tests.

    python -m kinehand_training.export_test_model --out DIR [--kind K] [--stages box,rot,scale]
        [--net pcnn|cnn] [--fault nan|batch] [--handedness]

Writes DIR/cascade.pt, DIR/manifest.json and DIR/reference.json: `images` (B, 176, 176),
`out`, `t`, `alpha`, `s` as the eager module returns them, and `joints_cube` (B, 21, 3):
FKINE (Python twin) and the back-transform, the cube-frame joints the Rust side must match.
`--handedness` adds an untrained handedness classifier (`handedness.py`) to the model and its
logits to the reference (`handedness`: of each image, its window at the eager t, α, s).

`--fault` exports a broken ParamNet for the service's fault tests, one that works on the
service's warm-up input (every pixel at the background value 1) and fails on real crops: `nan`
returns NaN, `batch` raises when a batch holds more than one frame. The manifest and reference
are the healthy model's.
"""

import argparse
import json
from pathlib import Path

import torch

from . import geometry as g
from .cascade import Cascade, Joints
from .export import export_cascade, script_cascade
from .fkine import LAYOUT_VERSION, typical_adult_shape
from .handedness import WINDOW_PX, Handedness, name_in_manifest, save
from .train import FORMAT, FORMAT_VERSION, parse_stages, variant_name


def test_images(batch: int, seed: int) -> torch.Tensor:
    """Blobs of depth on a +1 background: inputs in the value range the cascade sees."""
    gen = torch.Generator().manual_seed(seed)
    n = g.INPUT_PX
    c = (torch.arange(n, dtype=torch.float32) + 0.5) / n * 2.0 - 1.0
    y, x = torch.meshgrid(c, c, indexing="ij")
    images = torch.ones(batch, n, n)
    for b in range(batch):
        for _ in range(6):
            cx, cy = (torch.rand(2, generator=gen) - 0.5) * 0.8
            r = 0.1 + 0.2 * torch.rand(1, generator=gen)
            z = (torch.rand(1, generator=gen) - 0.5) * 0.6
            d2 = ((x - cx) ** 2 + (y - cy) ** 2) / r**2
            surface = z - 0.3 * r * torch.sqrt(torch.clamp(1.0 - d2, min=0.0))
            inside = d2 < 1.0
            images[b] = torch.where(inside & (surface < images[b]), surface, images[b])
    return images


class Faulty(torch.nn.Module):
    """A ParamNet that fails on crops with a hand in them (some pixel below 0.5)."""

    def __init__(self, inner: torch.nn.Module, fault: int):
        super().__init__()
        self.inner = inner
        self.patch = inner.patch
        self.fault = fault

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.broken(x, self.inner(x))

    def forward_patches(self, x: torch.Tensor) -> torch.Tensor:
        return self.broken(x, self.inner.forward_patches(x))

    def broken(self, x: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        if bool(x.min() < 0.5):
            if self.fault == 1:
                return out * float("nan")
            if x.size(0) > 1:
                raise RuntimeError("injected fault: this test model fails at batch > 1")
        return out


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", required=True)
    p.add_argument("--kind", default="variable", choices=("variable", "fixed", "direct"))
    p.add_argument("--stages", type=parse_stages, default=("box", "rot", "scale"))
    p.add_argument("--net", default="pcnn", choices=("pcnn", "cnn"), help="all four networks")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--fault", choices=("nan", "batch"), help="a broken ParamNet (see above)")
    p.add_argument("--handedness", action="store_true", help="with a handedness classifier")
    args = p.parse_args(argv)
    torch.manual_seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    mean_shape = torch.tensor(typical_adult_shape())
    model = Cascade(args.kind, args.net, args.stages, mean_shape, aux_net=args.net).eval()
    # small random weights at the output, so the untrained cascade stays in a sane range
    with torch.no_grad():
        for net in (model.box, model.rot, model.scale, model.param):
            net.head[-1].weight.mul_(0.05)
    images = test_images(args.batch, args.seed)
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "layout_version": LAYOUT_VERSION,
        "name": variant_name(args.kind, args.net, args.stages),
        "variant": {
            "kind": args.kind,
            "net": args.net,
            "aux_net": args.net,
            "stages": list(args.stages),
        },
        "arch": {"param_pcnn": model.param_pcnn, "aux_pcnn": model.aux_pcnn},
        "patches": model.patches(),
        "input_px": g.INPUT_PX,
        "cube_edge_mm": g.CUBE_EDGE_MM,
        "crop_px": model.crop_px,
        "aux_px": model.aux_px,
        "window_mm": g.WINDOW_MM,
        "outputs": "joints" if args.kind == "direct" else "params",
        "output_size": 63 if args.kind == "direct" else 61,
        "mean_bone_sum_mm": 1000.0,
        "mean_shape": [float(v) for v in mean_shape],
        "training": {"untrained": True, "seed": args.seed, "subjects": []},
    }
    export_cascade(model, manifest, out, images)
    with torch.no_grad():
        o, t, alpha, s = model(images)
        joints = g.from_normalized(Joints(args.kind)(o), t, alpha, s)
    ref = {
        "images": images.flatten().tolist(),
        "batch": args.batch,
        "out": o.flatten().tolist(),
        "t": t.flatten().tolist(),
        "alpha": alpha.tolist(),
        "s": s.tolist(),
        "joints_cube": joints.flatten().tolist(),
    }
    if args.handedness:
        side = Handedness()
        side.eval()
        with torch.no_grad():
            side.out.weight.mul_(1000.0)  # untrained logits are ~1e-3: make them O(1)
            half = g.pool_depth(images.unsqueeze(1), 2)
            ref["handedness"] = side(g.normalize_window(half, t, alpha, s, WINDOW_PX)).tolist()
        save(side, out)
        name_in_manifest(out)
    (out / "reference.json").write_text(json.dumps(ref))
    if args.fault:
        model.param = Faulty(model.param, 1 if args.fault == "nan" else 2)
        script_cascade(model).save(str(out / "cascade.pt"))


if __name__ == "__main__":
    main()
