"""PNG pictures (matplotlib, off screen). Called collectively; rank 0 draws."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpi4py import MPI  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from . import post  # noqa: E402


def _save(fig, ax, path, title: str = ""):
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _true_scale_axes(ax, tris):
    """3D axes fitted to the triangles (n, 3, 3), equal scale in x, y, z, labelled in mm."""
    lo, hi = tris.reshape(-1, 3).min(0), tris.reshape(-1, 3).max(0)
    ax.set_xlim(lo[0], hi[0]), ax.set_ylim(lo[1], hi[1]), ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(np.maximum(hi - lo, 1e-9 + 0.02 * (hi - lo).max()))
    ax.set_xlabel("x (mm)"), ax.set_ylabel("y (mm)"), ax.set_zlabel("z (mm)")


def surface(path, u, cell_values, label: str, title: str = "", cmap: str = "viridis", elev=25, azim=-60):
    """The deformed sheet, cells coloured by a DG0 field (NaN cells light grey), as a 3D view."""
    tris, vals = post.gather_triangles(u, cell_values)
    comm = u.function_space.mesh.comm
    if comm.rank == 0:
        fig = plt.figure(figsize=(7, 5.5))
        ax = fig.add_subplot(projection="3d")
        finite = np.isfinite(vals)
        lo, hi = (vals[finite].min(), vals[finite].max()) if finite.any() else (0.0, 1.0)
        norm = plt.Normalize(lo, hi if hi > lo else lo + 1e-12)
        colors = plt.get_cmap(cmap)(norm(np.where(finite, vals, lo)))
        colors[~finite] = (0.85, 0.85, 0.85, 1.0)
        pc = Poly3DCollection(tris, facecolors=colors, edgecolor="none", linewidth=0)
        ax.add_collection3d(pc)
        _true_scale_axes(ax, tris)
        ax.view_init(elev=elev, azim=azim)
        sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(sm, ax=ax, shrink=0.7, label=label)
        _save(fig, ax, path, title)
    comm.Barrier()


def curves(path, series: dict, xlabel: str, ylabel: str, title: str = "", loglog: bool = False, comm=MPI.COMM_WORLD):
    """Line plot of {label: (x, y)} series."""
    if comm.rank == 0:
        fig, ax = plt.subplots(figsize=(6, 4.5))
        for label, (x, y) in series.items():
            ax.plot(x, y, "o-", label=label)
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
                         elev=35, azim=-120, grey=None, comm=MPI.COMM_WORLD):
    """Triangles (n, 3, 3) coloured by vals (NaN: drawn light grey), with 3D polylines on top (rank 0)."""
    if comm.rank == 0:
        fig = plt.figure(figsize=(8, 6))
        ax = fig.add_subplot(projection="3d")
        finite = np.isfinite(vals)
        lim = np.nanmax(np.abs(vals)) if finite.any() else 1.0
        norm = plt.Normalize(-lim, lim) if cmap == "coolwarm" else plt.Normalize(np.nanmin(vals), np.nanmax(vals))
        colors = np.where(finite[:, None], plt.get_cmap(cmap)(norm(np.nan_to_num(vals))), (0.85, 0.85, 0.85, 1.0))
        ax.add_collection3d(Poly3DCollection(tris, facecolors=colors, edgecolor="none", linewidth=0))
        for ln in lines:
            ax.plot(ln[:, 0], ln[:, 1], ln[:, 2] + 0.3, color="k", lw=0.5)
        _true_scale_axes(ax, tris)
        ax.view_init(elev=elev, azim=azim)
        fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.6, label=label)
        _save(fig, ax, path, title)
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
