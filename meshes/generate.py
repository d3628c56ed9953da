"""Regenerate the default twisted-plate meshes in this folder (serial, a few seconds):

    .venv/bin/python meshes/generate.py            # 4 and 8 mm
    .venv/bin/python meshes/generate.py 2          # any other size(s)

Writes twisted_plate_<h>mm.msh (gmsh MSH 4.1, ASCII) from
``fenform.mould.TwistedPlate()`` with its default parameters (docs/design.md
section 4), and records in twisted_plate.json, per file, the node and
triangle counts and the gmsh version that meshed it (another gmsh version
meshes the same geometry slightly differently). ``fenform.mould.read_msh(path)``
loads a file with its physical names.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

import gmsh

from fenform.mould import TwistedPlate

HERE = Path(__file__).resolve().parent
MANIFEST = HERE / "twisted_plate.json"


def counts(path: Path) -> tuple[int, int]:
    """(nodes, triangles) of a .msh file."""
    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(str(path))
        nodes = len(gmsh.model.mesh.getNodes()[0])
        types, tags, _ = gmsh.model.mesh.getElements(2)
        return nodes, int(sum(len(t) for t in tags))
    finally:
        gmsh.finalize()


def main(sizes=(4.0, 8.0)) -> None:
    plate = TwistedPlate()
    manifest = json.loads(MANIFEST.read_text()) if MANIFEST.is_file() else {}
    manifest["parameters"] = {k: v for k, v in dataclasses.asdict(plate).items() if k != "h"}
    files = manifest.setdefault("files", {})
    for h in sizes:
        path = HERE / f"twisted_plate_{h:g}mm.msh"
        t0 = time.perf_counter()
        plate.write_msh(path, h)
        dt = time.perf_counter() - t0
        nodes, cells = counts(path)
        files[path.name] = {"h": h, "nodes": nodes, "triangles": cells, "gmsh": gmsh.__version__,
                            "bytes": path.stat().st_size}
        print(f"{path.name}: h = {h:g} mm, {nodes} nodes, {cells} triangles, "
              f"{path.stat().st_size / 1e6:.2f} MB, {dt:.1f} s (gmsh {gmsh.__version__})")
    MANIFEST.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main(tuple(float(a) for a in sys.argv[1:]) or (4.0, 8.0))
