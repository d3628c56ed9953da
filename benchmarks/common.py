"""Shared pieces of the benchmarks: run a scene in a fresh process, write tables."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_scene(scene: str, sets: list[str], ranks: int = 1, out: str | None = None) -> dict:
    """`fenform run SCENE --set ...` in a fresh process (on `ranks` MPI ranks); its summary. The
    output goes to a temporary folder, or to ``out`` (kept)."""
    with tempfile.TemporaryDirectory() as tmp:
        d = out or tmp
        cmd = [sys.executable, "-m", "fenform", "-q", "run", scene, *[x for s in sets for x in ("--set", s)],
               "--out", d]
        if ranks > 1:
            cmd = ["mpirun", "-n", str(ranks), *cmd]
        env = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
               "OMPI_MCA_rmaps_base_oversubscribe": "1", "OMP_NUM_THREADS": "1"}
        res = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if res.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr}")
        return json.loads((Path(d) / "summary.json").read_text())


def write_csv(path, rows: list[dict]):
    keys = list(rows[0])
    with open(path, "w") as f:
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join(f"{r[k]:.6g}" if isinstance(r[k], float) else str(r[k]) for k in keys) + "\n")


def write_markdown(path, rows: list[dict], columns: dict):
    """columns: {header: (key, format)}."""
    with open(path, "w") as f:
        f.write("| " + " | ".join(columns) + " |\n")
        f.write("|" + "---|" * len(columns) + "\n")
        for r in rows:
            f.write("| " + " | ".join(fmt.format(r[key]) for key, fmt in columns.values()) + " |\n")
