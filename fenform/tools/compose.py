"""Tools made of tools: ``ToolUnion``, ``Offset``, ``Inverted``, ``Translated``.

``ToolUnion(tools)``: the union of solids, gap = min_j g_j (mm; exact outside the union), with the
normal, closest point and ``distance`` flag of the tool that attains the minimum.

``Offset(tool, d)``: the tool grown by d >= 0 (mm) along its outward normal n: gap = g - d, the
same normal, closest point c + d n; exact for a smooth tool while d is below its smallest concave
radius of curvature. Its linearisation is the tool's own (the gradients of g and n do not change
with d).

``Inverted(tool)``: the closure of the tool's complement, gap -g and normal -n (a female mould
is the complement of its male grown by the clearance).

``Translated(tool, offset)``: the tool moved rigidly by ``offset`` (mm), gap g(x - offset); the
offset may change between queries (a tool moving along a prescribed path: set ``offset`` before
each step).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .base import RigidTool, ToolQuery


class ToolUnion(RigidTool):
    """The union of several solid tools: gap = min of the gaps (exact outside the union), its normal and point."""

    def __init__(self, tools: Sequence[RigidTool], name: str | None = None):
        self.tools = list(tools)
        if not self.tools:
            raise ValueError("ToolUnion needs at least one tool")
        self.name = name or "+".join(t.name for t in self.tools)

    def _query(self, x):
        qs = [t.query(x) for t in self.tools]
        g = np.stack([q.gap for q in qs])
        j = np.argmin(g, axis=0)
        rows = np.arange(len(x))
        return (g[j, rows], np.stack([q.normal for q in qs])[j, rows], np.stack([q.closest for q in qs])[j, rows],
                np.stack([q.distance for q in qs])[j, rows])


class Offset(RigidTool):
    """``tool`` grown by ``distance`` (mm) along its outward normal: gap - distance, same normal.

    The contact surface of a sheet whose mid-surface lies ``distance`` above the
    tool: e.g. a preform on a lower diaphragm of thickness t_d, ``Offset(tool,
    t_d + t_p / 2)``. Exact for a smooth tool while ``distance`` is below its
    smallest concave radius of curvature.
    """

    def __init__(self, tool: RigidTool, distance: float, name: str | None = None):
        d = float(distance)
        if not (np.isfinite(d) and d >= 0):
            raise ValueError(f"Offset: distance must be a non-negative number (mm), got {distance!r}")
        if not hasattr(tool, "query"):
            raise ValueError(f"Offset: tool must be a RigidTool, got {tool!r}")
        self.tool, self.distance = tool, d
        self.name = name or f"{tool.name}+{d:g}mm"

    def _query(self, x):
        q = self.tool.query(x)
        return q.gap - self.distance, q.normal, q.closest + self.distance * q.normal, q.distance

    def linearisation(self, points, step: float = 1e-3, normal_gradient: bool = True,
                      query: ToolQuery | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The tool's own: the gap's and normal's gradients do not change with the offset."""
        inner = None if query is None else ToolQuery(
            query.gap + self.distance, query.normal, query.closest - self.distance * query.normal, query.distance)
        return self.tool.linearisation(points, step, normal_gradient, inner)

    @property
    def gap_gradient_is_normal(self):
        return self.tool.gap_gradient_is_normal


class Inverted(RigidTool):
    """The closure of ``tool``'s complement: gap -g, normal -n, the same closest point. A sheet
    lying inside a cavity (a female mould: ``Inverted(Offset(male, clearance))``)."""

    def __init__(self, tool: RigidTool, name: str | None = None):
        if not hasattr(tool, "query"):
            raise ValueError(f"Inverted: tool must be a RigidTool, got {tool!r}")
        self.tool = tool
        self.name = name or f"inverted {tool.name}"

    def _query(self, x):
        q = self.tool.query(x)
        return -q.gap, -q.normal, q.closest, q.distance

    def linearisation(self, points, step: float = 1e-3, normal_gradient: bool = True,
                      query: ToolQuery | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The tool's own, negated."""
        inner = None if query is None else ToolQuery(-query.gap, -query.normal, query.closest, query.distance)
        dg, dn = self.tool.linearisation(points, step, normal_gradient, inner)
        return -dg, -dn

    @property
    def gap_gradient_is_normal(self):
        return self.tool.gap_gradient_is_normal


class Translated(RigidTool):
    """``tool`` moved rigidly by ``offset`` (a 3-vector, mm; the attribute may be set at any time):
    gap g(x - offset), the same normal, closest point c(x - offset) + offset."""

    def __init__(self, tool: RigidTool, offset=(0.0, 0.0, 0.0), name: str | None = None):
        if not hasattr(tool, "query"):
            raise ValueError(f"Translated: tool must be a RigidTool, got {tool!r}")
        self.tool = tool
        self.offset = offset
        self.name = name or f"moving {tool.name}"

    @property
    def offset(self) -> np.ndarray:
        return self._offset

    @offset.setter
    def offset(self, value):
        a = np.asarray(value, dtype=float).reshape(-1)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise ValueError(f"Translated: offset must be a finite 3-vector (mm), got {value!r}")
        self._offset = a

    def _query(self, x):
        q = self.tool.query(x - self._offset)
        return q.gap, q.normal, q.closest + self._offset, q.distance

    def linearisation(self, points, step: float = 1e-3, normal_gradient: bool = True,
                      query: ToolQuery | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The tool's own at the points moved back by the offset."""
        x = np.asarray(points, dtype=float) - self._offset
        inner = None if query is None else ToolQuery(query.gap, query.normal, query.closest - self._offset,
                                                      query.distance)
        return self.tool.linearisation(x, step, normal_gradient, inner)

    @property
    def gap_gradient_is_normal(self):
        return self.tool.gap_gradient_is_normal
