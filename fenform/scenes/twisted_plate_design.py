"""Scene ``twisted-plate-design``: the mould, the as-designed fibre paths and the kinematic flat preform.

Builds the twisted-plate mould (docs/design.md section 4) with gmsh, lays spanwise fibres in
strips of constant 3D width on its part (docs/design.md section 5: geodesic parallels of the
mid-chord curve, heat method), and un-drapes the strip net to the plane with
the pin-jointed-net rules (inextensible fibres, free shear): the first,
kinematic flat preform, in seconds. Writes the mould coloured by Gaussian
curvature with the strips, the flat preform with its fibre trajectories,
``fibre_path.csv`` (the flat mid-chord trajectory), ``design.xdmf`` (signed
distance and fibre direction on the as-designed part) and ``summary.json``.
"""

from __future__ import annotations

import dolfinx.fem
import numpy as np
import ufl
from mpi4py import MPI

from .. import compat, drape, fibres, plot, post, unforming
from ..config import ConfigError, Param
from ..io import on_rank0
from ..kinematics import Sheet
from ..mould import REGION_NAMES, TwistedPlate



class TwistedPlateDesign:
    name = "twisted-plate-design"
    description = "twisted-plate mould, as-designed spanwise fibre strips and the kinematic flat preform"
    params = [
        Param("h", 4.0, "mm", "element size of the mould mesh", min=0.5, max=20.0),
        Param("design_h", 4.0, "mm", "element size of the as-designed part mesh (fibre paths)", min=0.5, max=20.0),
        Param("strip_width", 4.0, "mm", "true 3D width w of a fibre strip (tow width)", min=0.5, max=50.0),
        Param("span", 240.0, "mm", "span S of the part", min=0.0, min_inclusive=False),
        Param("c_root", 140.0, "mm", "chord at the root", min=0.0, min_inclusive=False),
        Param("taper", 30.0, "mm", "chord reduction root -> tip"),
        Param("sweep", 12.0, "deg", "sweep of the mid-chord line"),
        Param("twist", 30.0, "deg", "twist at the tip"),
        Param("arch", 25.0, "mm", "spanwise arch"),
        Param("camber", 10.0, "mm", "chordwise camber"),
        Param("pictures", True, "", "write PNG pictures", kind="bool"),
    ]
    plate_keys = ("span", "c_root", "taper", "sweep", "twist", "arch", "camber")

    @classmethod
    def plate(cls, v: dict) -> TwistedPlate:
        return TwistedPlate(**{k: v[k] for k in cls.plate_keys}, h=v["h"])

    @classmethod
    def check(cls, v: dict):
        try:
            cls.plate(v)
        except ValueError as err:
            raise ConfigError(str(err)) from err

    @classmethod
    def run(cls, v: dict, out):
        comm = out.comm
        plate = cls.plate(v)
        w = v["strip_width"]
        out.summary.update(scene=cls.name, parameters=v)

        with out.stage("mould"):
            md = plate.build(comm, h=v["h"])
        mesh = md.mesh
        counts = {}
        for name in REGION_NAMES:
            cells = md.cell_tags.find(md.names[name])
            nloc = np.count_nonzero(cells < mesh.topology.index_map(2).size_local)
            counts[name] = comm.allreduce(int(nloc), op=MPI.SUM)
        dx = ufl.Measure("dx", domain=mesh, subdomain_data=md.cell_tags)
        area = comm.allreduce(dolfinx.fem.assemble_scalar(compat.form(1.0 * dx(md.names["part"]))), op=MPI.SUM)
        out.summary["mould"] = {"h_mm": v["h"], "cells": mesh.topology.index_map(2).size_global,
                                "nodes": mesh.geometry.index_map().size_global, "cells_per_group": counts,
                                "part_area_mm2": area, "part_area_exact_mm2": plate.part_area()}
        # Gaussian curvature of the part, analytic, on a fine parameter grid
        e, sg = np.meshgrid(np.linspace(0, 1, 121), np.linspace(-1, 1, 71), indexing="ij")
        P = plate.point(e, sg * plate.chord(e) / 2)
        K = plate.gaussian_curvature(P[..., 0], P[..., 1])
        out.summary["part_gaussian_curvature_per_mm2"] = {"min": float(K.min()), "max": float(K.max())}
        out.write_summary()

        with out.stage("fibre_paths"):
            design = fibres.design_preform(plate, h=v["design_h"], width=w, comm=comm)
        net, lines = design.net, design.net_lines
        width_dev = fibres.strip_width_deviation(net, w)
        out.summary["design"] = {
            "h_mm": v["design_h"], "strip_width_mm": w, "strips": int(len(lines) - 1),
            "fibre_lines": int(len(lines)), "dofs": compat.num_global_dofs(design.d.function_space),
            "strip_width_deviation_max": width_dev,
        }
        out.write_summary()

        with out.stage("kinematic_undrape"):
            mask = np.all(np.isfinite(net), axis=2)
            i0 = len(design.eta) // 2
            j0 = int(np.argmin(np.abs(lines)))
            flat = drape.undrape(np.nan_to_num(net), mask, seed_index=(i0, j0), generators="develop",
                                 normals=np.nan_to_num(design.net_normals))
            g3 = drape.net_geometry(np.nan_to_num(net), mask, normals=np.nan_to_num(design.net_normals))
            flat3 = np.concatenate([flat, np.zeros(flat.shape[:2] + (1,))], axis=2)
            fmask = mask & np.all(np.isfinite(flat), axis=2)
            g2 = drape.net_geometry(np.nan_to_num(flat3), fmask)
            shear = g2["shear"] - g3["shear"]
            shear = shear[np.isfinite(shear)]
        out.summary["kinematic"] = {"shear_deg_min": float(shear.min()), "shear_deg_max": float(shear.max()),
                                    "flat_nodes": int(fmask.sum())}
        mid = flat[:, j0][fmask[:, j0]]
        on_rank0(out.comm, unforming.write_trajectory, out.path("fibre_path.csv"), mid)
        d_out = post.nodal(design.d, design.mesh, name="signed_distance")
        a_out = post.nodal(fibres.fibre_direction(Sheet(design.mesh), design.d), design.mesh, (3,),
                           name="fibre_direction")
        out.write_fields("design", [d_out, a_out], 0.0)
        out.write_summary()

        if v["pictures"]:
            with out.stage("pictures"):
                tris, _ = post.gather_triangles(dolfinx.fem.Function(compat.function_space(mesh, "Lagrange", 1, (3,))))
                Kc = None
                if comm.rank == 0:
                    c = tris.mean(axis=1)
                    Kc = plate.gaussian_curvature(c[:, 0], c[:, 1])
                    region = plate.region(c[:, 0], c[:, 1])
                    Kc = np.where(region <= 1, Kc, np.nan)  # part and platform coloured
                step = max(1, len(lines) // 18)
                polys = [net[:, j][np.all(np.isfinite(net[:, j]), axis=1)] for j in range(0, len(lines), step)]
                plot.triangles_with_lines(out.path("mould_curvature.png"), tris, Kc, "Gaussian curvature (1/mm²)",
                                          lines=polys, comm=comm,
                                          title=f"twisted plate, h = {v['h']:g} mm; fibre strips every {step * w:g} mm")
                flines = [flat[:, j][fmask[:, j]] for j in range(len(lines)) if fmask[:, j].sum() > 1]
                plot.flat_lines(out.path("flat_preform.png"), flines, highlight=mid, comm=comm,
                                title=f"kinematic flat preform: {len(lines)} fibre lines, w = {w:g} mm")
        return out.summary
