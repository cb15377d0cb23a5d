"""Reads a `kinehand watch --rerun --save FILE.rrd` recording back with the pinned Rerun SDK
(scripts/viewer_deps.sh) and checks what docs/VIEWER.md says it holds.

    $KINEHAND_VIEWER_PYTHON scripts/check_rrd.py FILE.rrd

Prints one line per entity (`entity PATH rows N`), the checks' findings, and last
`rrd: N results, M images, mean error E mm, entities ok`; exits 1 with the reason when a
check fails.
"""

import math
import sys
from collections import defaultdict

from rerun.experimental import RrdReader

# Entities and the component each must carry (docs/VIEWER.md).
EXPECTED = {
    "/world": "ViewCoordinates:xyz",
    "/world/camera": "Pinhole:image_from_camera",
    "/world/camera/depth": "DepthImage:buffer",
    "/crop": "Image:buffer",
    "/world/hands/0/joints": "Points3D:positions",
    "/world/hands/0/bones": "LineStrips3D:strips",
    "/series/latency_ms": "Scalars:scalars",
    "/series/confidence": "Scalars:scalars",
    "/series/error_mm": "Scalars:scalars",
}


def fail(why: str) -> None:
    print(f"check_rrd: {why}")
    sys.exit(1)


def main(path: str) -> None:
    reader = RrdReader(path)
    recordings = reader.recordings()
    if len(recordings) != 1 or recordings[0].application_id != "kinehand":
        fail(f"expected one recording of application kinehand, found {recordings}")
    rows = defaultdict(int)
    values = defaultdict(list)
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        entity = chunk.entity_path
        component = EXPECTED.get(entity)
        if component is None or component not in batch.schema.names:
            continue
        column = batch.column(component).to_pylist()
        rows[entity] += sum(1 for v in column if v is not None)
        values[entity].extend(v for v in column if v is not None)
        if entity == "/crop":
            values["crop-format"].extend(
                f[0] for f in batch.column("Image:format").to_pylist() if f
            )
        if entity == "/world/camera/depth":
            formats = batch.column("DepthImage:format").to_pylist()
            values["depth-format"].extend(f[0] for f in formats if f)
    for entity, component in EXPECTED.items():
        print(f"entity {entity} rows {rows[entity]}")
        if rows[entity] == 0:
            fail(f"no {component} logged at {entity}")

    results = rows["/series/latency_ms"]
    for joints in values["/world/hands/0/joints"]:
        if len(joints) != 21:
            fail(f"a hand with {len(joints)} joints, not 21")
        for p in joints:
            # Metres in the camera frame: in front of it, within a few metres.
            if not all(math.isfinite(c) for c in p) or not 0.05 < p[2] < 5.0:
                fail(f"a joint at {p} m is not in front of the camera")
    for strips in values["/world/hands/0/bones"]:
        if [len(s) for s in strips] != [5] * 5:
            fail(
                f"finger chains of {[len(s) for s in strips]} points, not five of five"
            )
    for c in values["/series/confidence"]:
        if not 0.0 <= c[0] <= 1.0:
            fail(f"a confidence of {c[0]} outside [0, 1]")
    for f in values["crop-format"]:
        if (f["width"], f["height"]) != (176, 176):
            fail(f"a crop of {f['width']}x{f['height']}, not 176x176")
    for f in values["depth-format"]:
        if f["width"] * f["height"] == 0:
            fail("an empty depth image")
    images = rows["/world/camera/depth"]
    if rows["/crop"] != images:
        fail(f"{images} depth images but {rows['/crop']} crops")
    errors = [e[0] for e in values["/series/error_mm"]]
    mean_error = sum(errors) / len(errors)
    first = values["depth-format"][0]
    print(f"depth images {first['width']}x{first['height']}, crops 176x176")
    print(
        f"rrd: {results} results, {images} images, mean error {mean_error:.1f} mm, entities ok"
    )


if __name__ == "__main__":
    if len(sys.argv) != 2:
        fail("usage: check_rrd.py FILE.rrd")
    main(sys.argv[1])
