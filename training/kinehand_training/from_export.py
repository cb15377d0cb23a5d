"""A `--from` run folder out of an exported float cascade: its Box/Rot/ScaleNet for a ParamNet
trained on other data, when the training run that made the export is not at hand (a shipped
model, a fresh clone).

    python -m kinehand_training.from_export MODEL_DIR --out RUN_DIR
    python -m kinehand_training.train --from RUN_DIR --stages box,rot,scale --steps param=N ...

The eager cascade is rebuilt from the export's frozen constants (`quantize.rebuild`, which
checks it reproduces the export bit for bit) and written as RUN_DIR/checkpoint.pt with what
`train.py --from` reads: the weights, the Box/Rot/ScaleNet architecture, the scale reference
(the export's `mean_bone_sum_mm`) and the stages' training steps. Only float patch-CNN
exports can be rebuilt (an int8 export's layers are not plain linear layers): for
`models/default`, the float export is its git history's (docs/TRAINING.md).
"""

import argparse
import json
from pathlib import Path

import torch

from .quantize import rebuild


def checkpoint_from_export(model_dir: Path, out: Path) -> dict:
    """Writes OUT/checkpoint.pt from the export in MODEL_DIR; returns it."""
    model, manifest = rebuild(model_dir)
    training = manifest.get("training", {})
    stages = list(manifest["variant"]["stages"])
    ck = {
        "model": model.state_dict(),
        "args": {
            "aux_net": manifest["variant"]["aux_net"],
            "aux_pcnn": manifest["arch"]["aux_pcnn"],
        },
        "mean_bone_sum": float(manifest["mean_bone_sum_mm"]),
        "manifest_stages": stages,
        "steps": training.get("cascade_steps") or training.get("steps", {}),
        "from_export": str(model_dir),
    }
    out.mkdir(parents=True, exist_ok=True)
    torch.save(ck, out / "checkpoint.pt")
    (out / "from_export.json").write_text(
        json.dumps({"export": str(model_dir), "name": manifest["name"], "stages": stages}) + "\n"
    )
    return ck


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="a --from run folder out of an exported cascade")
    p.add_argument("model", help="exported float model folder (cascade.pt, manifest.json)")
    p.add_argument("--out", required=True, help="the run folder to write (checkpoint.pt)")
    args = p.parse_args(argv)
    ck = checkpoint_from_export(Path(args.model), Path(args.out))
    print(f"{args.out}/checkpoint.pt: {', '.join(ck['manifest_stages'])} from {args.model}")


if __name__ == "__main__":
    main()
