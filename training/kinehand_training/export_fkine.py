"""Export the FKINE twin as TorchScript for the Rust side (tch, libtorch 2.13).

    python -m kinehand_training.export_fkine --out fkine.pt

The saved module's forward takes Λ as float32 (B, 61) and returns the joints as float32
(B, 21, 3), mm, HANDS 2017 order. The module is scripted, then frozen (its constant buffers
folded into the graph); if freezing fails, the plain scripted module is saved instead.
A JSON side file `kinehand.json` (layout version, thumb constants) travels inside the archive.
"""

import argparse
import json
import sys
from pathlib import Path

import torch

from kinehand_training.fkine import (
    LAYOUT_VERSION,
    N_JOINTS,
    N_PARAMS,
    THUMB_PRONATION_RAD,
    THUMB_REST_DIRECTION_RAD,
    FKine,
)


def build(freeze: bool = True) -> torch.jit.ScriptModule:
    """The scripted (and, if it works, frozen) FKINE module, in eval mode."""
    scripted = torch.jit.script(FKine().eval())
    if not freeze:
        return scripted
    try:
        return torch.jit.freeze(scripted)
    except Exception as e:  # freezing is an optimisation; the scripted module is equivalent
        print(f"export_fkine: torch.jit.freeze failed ({e}); saving the scripted module")
        return scripted


def metadata() -> dict:
    return {
        "layout_version": LAYOUT_VERSION,
        "n_params": N_PARAMS,
        "n_joints": N_JOINTS,
        "thumb_rest_direction_rad": THUMB_REST_DIRECTION_RAD,
        "thumb_pronation_rad": THUMB_PRONATION_RAD,
        "input": "float32 (B, 61)",
        "output": "float32 (B, 21, 3), mm, HANDS 2017 order",
    }


def export(out: Path, freeze: bool = True) -> torch.jit.ScriptModule:
    module = build(freeze)
    # smoke check before writing: float32 in, float32 (B, 21, 3) out
    probe = module(torch.zeros(2, N_PARAMS, dtype=torch.float32))
    assert probe.shape == (2, N_JOINTS, 3), f"unexpected output shape {tuple(probe.shape)}"
    assert probe.dtype == torch.float32, f"unexpected output dtype {probe.dtype}"
    out.parent.mkdir(parents=True, exist_ok=True)
    extra = {"kinehand.json": json.dumps(metadata(), indent=2)}
    torch.jit.save(module, str(out), _extra_files=extra)
    return module


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="where to write the .pt file")
    ap.add_argument("--no-freeze", action="store_true", help="save the scripted module as is")
    args = ap.parse_args(argv)
    export(args.out, freeze=not args.no_freeze)
    print(f"export_fkine: wrote {args.out} (layout version {LAYOUT_VERSION})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
