"""int8 export of a trained cascade: the fully connected layers of every network (all but each
network's output layer) run as int8 matrix products (fbgemm through libtorch), with
per-channel weight scales and activation scales calibrated once on training frames.

    python -m kinehand_training.quantize MODEL_DIR --calib DATA_DIR --out OUT_DIR

Why: at batch 1 the cascade's cost is its 7.6 MB of fully connected weights read per call
(docs/PERFORMANCE.md); in int8 they are 1.9 MB, which stays in the caches better and reads
four times faster. Static (calibrated) activation scales, not dynamic ones: a dynamic
scale is taken over the whole batch, so a frame's pose would depend on the frames batched
with it (measured: up to 0.1 rad of α_z); with fixed scales a frame gives the same result at
any batch size.

MODEL_DIR is an exported model (`cascade.pt` + `manifest.json`, e.g. `models/default` or a
training run): the eager cascade is rebuilt from the frozen module's constants and checked to
give the export's outputs bit for bit before anything is quantized, so this works on a
shipped model whose training checkpoint is not at hand. DATA_DIR is a synthetic set of the
training distribution (`kinehand data synth`), never a test set.
"""

import argparse
import json
import shutil
import sys
from pathlib import Path

import torch
from torch import nn
from torch.ao.quantization import DeQuantStub, QuantStub

from . import shards
from .cascade import Cascade
from .export import export_cascade

NETS = ("box", "rot", "scale", "param")
ENGINE = "x86"


def rebuild(model_dir: Path) -> tuple[Cascade, dict]:
    """The eager cascade of an export, its weights taken from the frozen graph's constants in
    the order the stage entries use them; raises unless it reproduces the export exactly."""
    manifest = json.loads((model_dir / "manifest.json").read_text())
    scripted = torch.jit.load(str(model_dir / manifest.get("export", {}).get("file", "cascade.pt")))
    v = manifest["variant"]
    if v.get("net") != "pcnn" or v.get("aux_net") != "pcnn":
        raise ValueError(f"{model_dir}: only patch-CNN cascades can be rebuilt (found {v})")
    model = Cascade(
        v["kind"],
        v["net"],
        tuple(v["stages"]),
        torch.tensor(manifest["mean_shape"]),
        manifest["crop_px"],
        aux_net=v["aux_net"],
        param_pcnn=manifest["arch"]["param_pcnn"],
        aux_pcnn=manifest["arch"]["aux_pcnn"],
    ).eval()
    state = model.state_dict()
    for net in model.stage_names + ["param"]:
        graph = getattr(scripted, f"{net}_stage").graph
        layers, scales = [], []
        for node in graph.nodes():
            inputs = list(node.inputs())
            if node.kind() in ("aten::conv2d", "aten::linear"):
                layers += [inputs[1].toIValue(), inputs[2].toIValue()]
            elif node.kind() in ("aten::mul", "aten::add"):
                scales += [
                    i.toIValue()
                    for i in inputs
                    if i.node().kind() == "prim::Constant"
                    and isinstance(i.toIValue(), torch.Tensor)
                ]
        keys = [k for k in state if k.startswith(net + ".")]
        if len(keys) != len(layers):
            raise ValueError(f"{net}: {len(layers)} weights in the graph, {len(keys)} in the net")
        for k, t in zip(keys, layers, strict=True):
            if t.shape != state[k].shape:
                raise ValueError(f"{k}: {tuple(t.shape)} in the graph, {tuple(state[k].shape)}")
            state[k] = t.clone()
        if net == "param" and scales:
            state["lam_unit"], state["lam_offset"] = (t.clone() for t in scales)
    model.load_state_dict(state)
    sample = torch.where(
        torch.rand(8, 176, 176, generator=torch.Generator().manual_seed(0)) < 0.3,
        torch.full((8, 176, 176), 0.1),
        torch.ones(8, 176, 176),
    )
    with torch.no_grad():
        diff = max(
            float((a - b).abs().max()) for a, b in zip(model(sample), scripted(sample), strict=True)
        )
    if diff != 0.0:
        raise ValueError(f"{model_dir}: the rebuilt cascade differs from the export by {diff}")
    return model, manifest


class QuantHead(nn.Module):
    """A patch CNN's head (FC, ReLU, FC, ReLU, out) with both hidden layers in int8: the
    features are quantized at a fixed, calibrated scale, the output layer stays float."""

    def __init__(self, head: nn.Sequential):
        super().__init__()
        self.quant = QuantStub()
        self.hidden = nn.Sequential(head[0], head[1], head[2], head[3])
        self.dequant = DeQuantStub()
        self.out = head[4]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.dequant(self.hidden(self.quant(x))))


def quantize_heads(model: Cascade, calib: torch.Tensor, batch: int = 50) -> Cascade:
    """Every network's hidden FC layers in int8, activation scales calibrated on `calib`
    (B, 176, 176) run through the whole cascade (each network sees the windows the stages
    before it cut)."""
    torch.backends.quantized.engine = ENGINE
    qconfig = torch.ao.quantization.get_default_qconfig(ENGINE)
    for name in NETS:
        net = getattr(model, name, None)
        if net is None:
            continue
        head = QuantHead(net.head)
        torch.ao.quantization.fuse_modules(head.hidden, [["0", "1"], ["2", "3"]], inplace=True)
        head.qconfig = qconfig
        head.out.qconfig = None
        net.head = head
    torch.ao.quantization.prepare(model, inplace=True)
    with torch.no_grad():
        for i in range(0, calib.size(0), batch):
            model(calib[i : i + batch])
    torch.ao.quantization.convert(model, inplace=True)
    return model.eval()


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="int8 export of a trained cascade")
    p.add_argument("model", help="exported model folder (cascade.pt, manifest.json)")
    p.add_argument("--calib", required=True, help="synthetic training-distribution set")
    p.add_argument("--frames", type=int, default=1000, help="calibration frames (default 1000)")
    p.add_argument("--out", required=True, help="output folder")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    src, out = Path(args.model), Path(args.out)
    model, manifest = rebuild(src)
    data = shards.load(args.calib, limit=args.frames)
    calib = data.images.float()
    model = quantize_heads(model, calib)
    out.mkdir(parents=True, exist_ok=True)
    for f in ("log.jsonl",):
        if (src / f).exists() and src.resolve() != out.resolve():
            shutil.copy(src / f, out / f)
    source = dict(manifest.get("export", {}))
    manifest.pop("export", None)
    diff = export_cascade(model, manifest, out, calib[:8])
    written = json.loads((out / "manifest.json").read_text())
    written["export"]["quantized"] = {
        "scheme": "int8 hidden FC layers (static: per-channel weights, calibrated activations), "
        "output layers and convolutions float32",
        "engine": ENGINE,
        "command": "python -m kinehand_training.quantize "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "from_bytes": source.get("bytes"),
        "calibration": {
            "data": str(args.calib),
            "frames": int(calib.size(0)),
            "data_manifest": {
                k: data.manifest.get(k)
                for k in ("seed", "subjects", "frames_per_subject", "frame_seed", "poses")
            },
        },
    }
    (out / "manifest.json").write_text(json.dumps(written, indent=2) + "\n")
    print(f"quantized {manifest['name']} to {out} (eager vs exported {diff:.2e})")


if __name__ == "__main__":
    main()
