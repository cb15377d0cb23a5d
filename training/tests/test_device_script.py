"""scripts/train_device.sh, the GPU machine's prepared run, with its tiny budget on the CPU and
the renderer that links no libtorch (what that machine gets)."""

import json
import os
import subprocess

import pytest

from kinehand_training import stream

ROOT = stream.ROOT
DATAGEN = ROOT / "target" / "release" / "kinehand-datagen"

if not DATAGEN.exists():
    if os.environ.get("KINEHAND_REQUIRE_BINARIES"):
        raise RuntimeError(f"{DATAGEN} is missing (scripts/test.sh builds it)")
    pytest.skip(f"{DATAGEN} is missing", allow_module_level=True)


def test_the_device_script_trains_and_exports_the_whole_cascade_on_a_tiny_budget(tmp_path):
    env = dict(os.environ, BUDGET="tiny", DEVICE="cpu", OUT=str(tmp_path / "out"))
    env.pop("KINEHAND_BIN", None)
    (tmp_path / "out").mkdir()
    run = tmp_path / "run"
    done = subprocess.run(
        ["bash", str(ROOT / "scripts" / "train_device.sh"), str(run)],
        env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    m = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert m["training"]["steps"] == {"box": 4, "rot": 4, "scale": 4, "param": 8}
    assert m["training"]["data"].startswith("stream:")
    assert m["arch"]["param_pcnn"] == "1|16k3/2,32/2,64/2|512"
    assert (tmp_path / "out" / "cascade.pt").stat().st_size > 0
