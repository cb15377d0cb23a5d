"""TorchScript export of a trained cascade: `cascade.pt` (scripted and frozen: weights folded
into the graph as constants) and `manifest.json` beside it — what the Rust estimator
(estimator/) loads.

`torch.jit.optimize_for_inference` is not applied: its MKLDNN-converted graph saves, but
torch 2.13 cannot load it back ("required keyword attribute 'value' is undefined").
"""

import json
import os
from pathlib import Path

import torch

from .cascade import Cascade


def script_cascade(model: Cascade) -> torch.jit.ScriptModule:
    """Scripted and frozen for inference."""
    model = model.eval()
    return torch.jit.freeze(torch.jit.script(model))


def max_difference(model: Cascade, scripted: torch.jit.ScriptModule, x: torch.Tensor) -> float:
    """The largest absolute difference between the eager and the exported outputs on `x`."""
    with torch.no_grad():
        a = model.eval()(x)
        b = scripted(x)
    return max(float((u - v).abs().max()) for u, v in zip(a, b, strict=True))


def export_cascade(model: Cascade, manifest: dict, out: Path, sample: torch.Tensor) -> float:
    """Write `out/cascade.pt` and `out/manifest.json`; returns the eager/exported difference
    on `sample` (B, 176, 176), which is also recorded in the manifest."""
    out = Path(out)
    scripted = script_cascade(model)
    diff = max_difference(model, scripted, sample)
    tmp = out / "cascade.pt.tmp"
    scripted.save(str(tmp))
    os.replace(tmp, out / "cascade.pt")
    manifest = dict(manifest)
    manifest["export"] = {
        "torch": torch.__version__,
        "file": "cascade.pt",
        "bytes": (out / "cascade.pt").stat().st_size,
        "eager_vs_exported_max_abs": diff,
        "checked_on_frames": int(sample.size(0)),
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return diff
