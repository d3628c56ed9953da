"""PNG pictures, off screen. Called collectively; rank 0 draws.

3D views of sheets and moulds are pyvista (VTK) renders: shaded, smooth-lit triangles, a colour
bar, a fixed camera (``fenform.render``, in a child process). 2D plots (curves, flat preforms)
are matplotlib. Where VTK cannot render off screen (no EGL or OSMesa library, or pyvista
missing), a 3D picture is skipped with a warning; a run never fails for want of a picture.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpi4py import MPI  # noqa: E402

from . import post  # noqa: E402


log = logging.getLogger("fenform")

#: s: a 3D render taking longer than this is given up (its picture skipped)
RENDER_TIMEOUT = 300.0


def render(path, surfaces, label: str = "", title: str = "", cmap: str = "viridis", clim=None, elev=30.0,
           azim=-60.0, lines=()) -> bool:
    """A 3D picture of triangle sets (rank 0 only, no communication), rendered by pyvista in a
    child process (``fenform.render``): VTK's wheel and dolfinx's libraries conflict in one process
    (VTK aborted with std::bad_alloc), and a child's failure cannot end the run. Where the picture
    cannot be made the reason is logged as a warning and False returned; True once written.

    surfaces: a list of (tris (n, 3, 3) in mm, values (n,) or None); see ``fenform.render.render``
    for the colours, ``clim``, the camera (``elev``, ``azim`` in degrees) and ``lines``."""
    path = Path(path)
    data = {"label": label, "title": title, "cmap": cmap, "elev": float(elev), "azim": float(azim),
            "clim": [] if clim is None else [float(c) for c in clim], "n_surfaces": len(surfaces),
            "n_lines": len(lines)}
    arrays = {}
    for i, (tris, vals) in enumerate(surfaces):
        arrays[f"tris_{i}"] = np.asarray(tris, dtype=float).reshape(-1, 3, 3)
        if vals is not None:
            arrays[f"vals_{i}"] = np.asarray(vals, dtype=float)
    for i, ln in enumerate(lines):
        arrays[f"line_{i}"] = np.asarray(ln, dtype=float).reshape(-1, 3)
    try:
        with tempfile.TemporaryDirectory(prefix="fenform-render-") as tmp:
            job = Path(tmp) / "scene.npz"
            np.savez(job, meta=json.dumps(data), **arrays)
            # the child sees no MPI: it must not join the parent's MPI job
            env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PMI_", "HYDRA_"))}
            done = subprocess.run([sys.executable, "-m", "fenform.render", str(job), str(path)], env=env,
                                  capture_output=True, text=True, timeout=RENDER_TIMEOUT)
    except (OSError, subprocess.TimeoutExpired) as err:
        log.warning("fenform: picture %s skipped: the renderer did not finish (%s)", path.name, err)
        return False
    if done.returncode != 0 or not path.exists():
        lines_out = [ln for ln in (done.stderr or "").splitlines() if ln.strip()]
        why = lines_out[-1] if lines_out else f"exit status {done.returncode}"
        log.warning("fenform: picture %s skipped: %s", path.name, why)
        return False
    return True


def surface(path, u, cell_values, label: str, title: str = "", cmap: str = "viridis", elev=25, azim=-60,
            clim=None):
    """The deformed sheet, cells coloured by a DG0 field (NaN cells light grey), as a 3D render
    (``render``; skipped with a warning where none can be made)."""
    tris, vals = post.gather_triangles(u, cell_values)
    comm = u.function_space.mesh.comm
    if comm.rank == 0:
        render(path, [(tris, vals)], label=label, title=title, cmap=cmap, clim=clim, elev=elev, azim=azim)
    comm.Barrier()


def curves(path, series: dict, xlabel: str, ylabel: str, title: str = "", loglog: bool = False,
           markers: bool = True, vlines=(), comm=MPI.COMM_WORLD):
    """Line plot of {label: (x, y)} series (with point markers unless ``markers`` is False), and
    dashed vertical lines at the x values ``vlines`` (thresholds)."""
    if comm.rank == 0:
        fig, ax = plt.subplots(figsize=(6, 4.5))
        for label, (x, y) in series.items():
            ax.plot(x, y, "o-" if markers else "-", label=label)
        for x in vlines:
            ax.axvline(x, color="0.4", linestyle="--", linewidth=0.8)
        if loglog:
            ax.set_xscale("log"), ax.set_yscale("log")
        ax.set_xlabel(xlabel), ax.set_ylabel(ylabel)
        if title:
            ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(path, dpi=130)
        plt.close(fig)
    comm.Barrier()


def triangles_with_lines(path, tris, vals, label: str, lines=(), title: str = "", cmap: str = "coolwarm",
                         elev=35, azim=-120, comm=MPI.COMM_WORLD):
    """Triangles (n, 3, 3) coloured by vals (NaN: light grey; with ``coolwarm`` a range symmetric
    about 0), with 3D polylines on top, lifted 0.3 mm (rank 0; ``render``)."""
    if comm.rank == 0:
        finite = np.isfinite(vals)
        clim = None
        if cmap == "coolwarm" and finite.any():
            lim = float(np.abs(vals[finite]).max()) or 1.0
            clim = (-lim, lim)
        lifted = [np.asarray(ln, dtype=float) + np.array([0.0, 0.0, 0.3]) for ln in lines]
        render(path, [(tris, vals)], label=label, title=title, cmap=cmap, clim=clim, elev=elev, azim=azim,
               lines=lifted)
    comm.Barrier()


def flat_lines(path, lines, outline=None, highlight=None, title: str = "", comm=MPI.COMM_WORLD):
    """2D polylines (the fibre trajectories of a flat preform), equal axes, mm (rank 0)."""
    if comm.rank == 0:
        fig, ax = plt.subplots(figsize=(7, 8))
        for ln in lines:
            ax.plot(ln[:, 0], ln[:, 1], color="tab:blue", lw=0.6)
        if highlight is not None:
            ax.plot(highlight[:, 0], highlight[:, 1], color="tab:red", lw=1.5, label="mid-chord trajectory")
            ax.legend(loc="upper right")
        if outline is not None:
            ax.plot(outline[:, 0], outline[:, 1], color="k", lw=1.0)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)"), ax.set_ylabel("y (mm)")
        if title:
            ax.set_title(title)
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=130)
        plt.close(fig)
    comm.Barrier()


def top_view_map(path, points, triangles, values, label: str, title: str = "", vmax: float | None = None,
                 levels=(2.0, 5.0), outline=None, comm=MPI.COMM_WORLD):
    """A top view (x, y) of triangles coloured by per-cell ``values`` (NaN cells left out), on the
    colour scale 0 to ``vmax`` (e.g. the same for two runs to compare), with the contours of the
    cell values at ``levels`` (from the vertex averages) and an optional closed ``outline``
    (rank 0; mm, equal axes)."""
    if comm.rank == 0:
        import matplotlib.tri as mtri

        P, T, v = np.asarray(points), np.asarray(triangles), np.asarray(values, dtype=float)
        ok = np.isfinite(v)
        if not ok.any():
            log.warning("%s: no cell has a value; no picture", path)
            comm.Barrier()
            return
        fig, ax = plt.subplots(figsize=(7, 8))
        tri = mtri.Triangulation(P[:, 0], P[:, 1], T[ok])
        pc = ax.tripcolor(tri, facecolors=v[ok], cmap="magma_r", vmin=0.0, vmax=vmax or float(np.nanmax(v)))
        fig.colorbar(pc, ax=ax, label=label, shrink=0.8)
        node = np.zeros(len(P))
        count = np.zeros(len(P))
        for k in range(3):
            np.add.at(node, T[ok, k], v[ok])
            np.add.at(count, T[ok, k], 1.0)
        used = count > 0
        node[used] /= count[used]
        node[~used] = np.nan
        cs = ax.tricontour(tri, np.nan_to_num(node), levels=list(levels), colors=["tab:cyan", "tab:blue"],
                           linewidths=1.0)
        ax.clabel(cs, fmt="%g°", fontsize=8)
        if outline is not None:
            o = np.asarray(outline)
            ax.plot(np.r_[o[:, 0], o[:1, 0]], np.r_[o[:, 1], o[:1, 1]], color="k", lw=0.8)
        _top_view_axes(ax, title)
        fig.savefig(path, dpi=130, bbox_inches="tight")
        plt.close(fig)
    comm.Barrier()


def signed_map(path, panels, label: str, marks=(), title: str = "", marks_label: str = "holders at rest",
               comm=MPI.COMM_WORLD) -> float | None:
    """Top views (x, y) side by side, one per panel, of triangles coloured by signed per-cell values
    (e.g. the deviation from the smoothed surface in mm, or a shear angle in degrees) on one
    diverging scale symmetric about 0 shared by all panels, so that panels compare by colour, with
    ``marks`` (an (n, 2) array of points, e.g. the holders' rest positions) drawn as black rings on
    each, named ``marks_label`` in the legend (rank 0; mm, equal axes). NaN cells are left out.

    panels: a list of (points (n, 2 or 3), triangles (m, 3), values (m,), subtitle).
    Returns the scale's limit, the largest |value| over the panels (on rank 0; None elsewhere).
    ValueError if ``panels`` is empty or a panel's values do not match its triangles."""
    lim, err, data = None, None, []
    if comm.rank == 0:  # (checked on rank 0, raised on every rank)
        if not panels:
            err = f"{path}: no panels to draw"
        for k, (P, T, v, sub) in enumerate(panels or ()):
            P, T, v = np.asarray(P, dtype=float), np.asarray(T), np.asarray(v, dtype=float)
            if v.shape != (len(T),):
                err = f"{path}: panel {k} ({sub!r}) has {v.size} values for {len(T)} triangles"
            data.append((P, T, v, sub))
    err = comm.bcast(err, root=0)
    if err:
        raise ValueError(err)
    if comm.rank == 0:
        import matplotlib.tri as mtri

        finite = [np.abs(v[np.isfinite(v)]) for _, _, v, _ in data]
        lim = max((float(a.max()) for a in finite if a.size), default=0.0)
        scale = lim or 1.0
        n = len(data)
        fig, axes = plt.subplots(1, n, figsize=(5.6 * n + 1.2, 5.6), squeeze=False, layout="constrained")
        m = np.asarray(marks, dtype=float).reshape(-1, 2)
        for ax, (P, T, v, sub) in zip(axes[0], data):
            ok = np.isfinite(v)
            pc = ax.tripcolor(mtri.Triangulation(P[:, 0], P[:, 1], T[ok]), facecolors=v[ok], cmap="coolwarm",
                              vmin=-scale, vmax=scale)
            if len(m):
                ax.plot(m[:, 0], m[:, 1], "o", mfc="none", mec="k", ms=12, mew=1.5, label=marks_label)
                ax.legend(loc="upper right", fontsize=8)
            _top_view_axes(ax, sub)
        fig.colorbar(pc, ax=list(axes[0]), label=label, shrink=0.8)
        if title:
            fig.suptitle(title, fontsize=10)
        fig.savefig(path, dpi=130, bbox_inches="tight")
        plt.close(fig)
    comm.Barrier()
    return lim


def _top_view_axes(ax, title: str):
    """A top view's equal axes in mm and its title."""
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title, fontsize=9)
