"""Every demo runs, on a coarse setting, and passes its own assertion (serial and under MPI)."""

import os
import pathlib
import runpy

import pytest

DEMOS = sorted((pathlib.Path(__file__).parents[1] / "demos").glob("demo_*.py"))
#: FENFORM_DEMO_H per demo (mm): the forming demos at their default, 16 mm (a P2 stack), the dome
#: demo at its own default (16 mm), the others coarser than theirs
SIZES = {"demo_forming": "16.0", "demo_mould": "16.0", "demo_unforming": "16.0", "demo_dome": "16.0",
         "demo_pipeline": "16.0"}


@pytest.mark.parametrize("path", DEMOS, ids=[p.stem for p in DEMOS])
def test_demo(path, monkeypatch):
    monkeypatch.setitem(os.environ, "FENFORM_DEMO_H", SIZES.get(path.stem, "8.0"))
    runpy.run_path(str(path), run_name="__main__")
