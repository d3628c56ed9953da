"""3D pictures with pyvista (VTK), off screen: the worker behind ``fenform.plot.render``.

``python -m fenform.render SCENE.npz OUT.png`` renders the triangle sets and polylines that
``fenform.plot.render`` saved, and exits with status 0 once the PNG is written. It runs in a
child process of its own: VTK's wheel and dolfinx's libraries conflict in one process, and a
renderer that fails must not end a simulation. It imports neither dolfinx nor MPI.

Without a display VTK is pointed at EGL, or OSMesa, before it opens a window (its default X
window fails first, with a warning). A missing pyvista or neither library found: exit status 3
and the reason as the last line on stderr.
"""

from __future__ import annotations

import ctypes.util
import json
import os
import sys

import numpy as np

#: light grey of cells without a value (NaN) and of surfaces without values
GREY = (0.82, 0.82, 0.82)


class RenderUnavailable(RuntimeError):
    """No off-screen rendering here (no pyvista, or no EGL or OSMesa library without a display)."""


def pyvista():
    """The pyvista module, set up for off-screen rendering; raises ``RenderUnavailable``."""
    if not os.environ.get("DISPLAY") and "VTK_DEFAULT_OPENGL_WINDOW" not in os.environ:
        if ctypes.util.find_library("EGL"):
            os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkEGLRenderWindow"
        elif ctypes.util.find_library("OSMesa"):
            os.environ["VTK_DEFAULT_OPENGL_WINDOW"] = "vtkOSOpenGLRenderWindow"
        else:
            raise RenderUnavailable("no display, and neither libEGL nor libOSMesa is installed")
    try:
        import pyvista as pv
    except ImportError as err:
        raise RenderUnavailable(f"pyvista is not installed ({err})") from err
    pv.OFF_SCREEN = True
    return pv


def polydata(pv, tris, vals=None):
    """Triangles (n, 3, 3) as one PolyData with coincident vertices merged (so that shading is
    smooth across cells), ``vals`` (n,) as its cell scalars "value" (NaN allowed)."""
    tris = np.asarray(tris, dtype=float).reshape(-1, 3, 3)
    n = len(tris)
    faces = np.hstack([np.full((n, 1), 3), np.arange(3 * n).reshape(n, 3)]).ravel()
    mesh = pv.PolyData(tris.reshape(-1, 3), faces)
    if vals is not None:
        mesh.cell_data["value"] = np.asarray(vals, dtype=float)
    size = float(np.ptp(tris.reshape(-1, 3), axis=0).max()) if n else 1.0
    return mesh.clean(tolerance=1e-9 * max(size, 1.0), absolute=True)


def render(path, surfaces, label: str = "", title: str = "", cmap: str = "viridis", clim=None, elev=30.0,
           azim=-60.0, lines=(), window=(1200, 900)):
    """Render triangle sets to the PNG ``path``.

    surfaces: (tris (n, 3, 3), values (n,) or None) pairs. Values colour their cells through
    ``cmap`` with one vertical colour bar titled ``label``, over ``clim`` (default: the values'
    finite range); NaN cells and surfaces without values are ``GREY``. lines: polylines (m, 3),
    drawn in black on top. Smooth shading with a headlight and some specular light. The camera
    looks at the scene's centre from elevation ``elev`` and azimuth ``azim`` (degrees, as
    matplotlib's ``view_init``: the view direction (cos e cos a, cos e sin a, sin e)), z up, the
    coloured cells in view (the whole scene if none). Raises ``RenderUnavailable``."""
    pv = pyvista()
    values = [np.asarray(v) for _, v in surfaces if v is not None and np.isfinite(v).any()]
    if not clim and values:
        finite = np.concatenate([v[np.isfinite(v)] for v in values])
        clim = (float(finite.min()), float(finite.max()))
    if clim and clim[1] <= clim[0]:
        clim = (clim[0], clim[0] + max(1e-12, 1e-9 * abs(clim[0])))
    plotter = pv.Plotter(off_screen=True, window_size=window)
    plotter.set_background("white")
    bar = dict(title=label + "\n", color="black", vertical=True, position_x=0.89, position_y=0.15, height=0.6,
               width=0.03, title_font_size=16, label_font_size=15, fmt="%.3g")
    shown_bar, focus = False, []
    for tris, vals in surfaces:
        if len(tris) == 0:
            continue
        coloured = vals is not None and np.isfinite(vals).any()
        mesh = polydata(pv, tris, vals if coloured else None)
        if coloured:
            plotter.add_mesh(mesh, scalars="value", cmap=cmap, clim=clim, nan_color=GREY, smooth_shading=True,
                             show_scalar_bar=not shown_bar, scalar_bar_args=bar, specular=0.25)
            shown_bar = True
            focus.append(np.asarray(tris).reshape(-1, 3, 3)[np.isfinite(vals)].reshape(-1, 3))
        else:
            plotter.add_mesh(mesh, color=GREY, smooth_shading=True, specular=0.25)
    for ln in lines:
        if len(ln) > 1:
            plotter.add_mesh(pv.lines_from_points(np.asarray(ln, dtype=float)), color="black", line_width=1.5)
    if title:
        plotter.add_text(title, position="upper_left", font_size=10, color="black")
    e, a = np.radians(elev), np.radians(azim)
    plotter.view_vector((np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)), viewup=(0.0, 0.0, 1.0))
    if focus:
        pts = np.concatenate(focus)
        lo, hi = pts.min(0), pts.max(0)
        plotter.reset_camera(bounds=(lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]))
    else:
        plotter.reset_camera()
    plotter.camera.zoom(1.1)
    plotter.screenshot(str(path))
    plotter.close()


def _main(argv) -> int:
    if len(argv) != 2:
        print("usage: python -m fenform.render SCENE.npz OUT.png", file=sys.stderr)
        return 2
    job, path = argv
    with np.load(job) as data:
        meta = json.loads(str(data["meta"]))
        surfaces = [(data[f"tris_{i}"], data[f"vals_{i}"] if f"vals_{i}" in data else None)
                    for i in range(meta["n_surfaces"])]
        lines = [data[f"line_{i}"] for i in range(meta["n_lines"])]
    try:
        render(path, surfaces, label=meta["label"], title=meta["title"], cmap=meta["cmap"],
               clim=tuple(meta["clim"]) or None, elev=meta["elev"], azim=meta["azim"], lines=lines)
    except RenderUnavailable as err:
        print(f"no off-screen rendering: {err}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
