"""Adaptive stepping along a load or time parameter t, shared by every driver.

``StepController`` holds the step rule that ``LoadStepper``, ``QuasiStatic`` and ``Dynamic`` all
follow: the next step is dt (no sliver shorter than a fifth of a step left at the end); a step
that fails is retried from the last converged state at half its size, until it would fall below
dt_min; a step that converged in at most ``easy_iterations`` Newton iterations grows the next by
``growth`` (up to dt_max), once the last ``cooldown`` steps needed no cut-back (0: after every
easy step); ``Stepping`` holds these settings for a driver. ``SecantPredictor`` is the load
steppers' start for Newton: the linear extrapolation of the last two converged states.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Stepping:
    """A driver's load steps: t from ``t0`` to ``t_end``, the first step ``dt0``, at least
    ``dt_min`` and at most ``dt_max``; after a step of at most ``easy_iterations`` Newton
    iterations the next grows by ``growth`` (``StepController``)."""

    dt0: float = 0.25
    dt_min: float = 1e-4
    dt_max: float = 1.0
    growth: float = 1.5
    easy_iterations: int = 10
    t0: float = 0.0
    t_end: float = 1.0


class StepController:
    """Steps from t0 to t_end: ``next_time()`` (or ``next_step()``), then ``accept(t_new, iterations,
    cutbacks)`` or ``cut_back(h)`` (False: the halved step would be below dt_min; dt is unchanged).

    dt0: the first step (at most dt_max and the whole interval); dt_min, dt_max: the bounds;
    tolerance: t counts as t_end within it (relative to max(1, |t_end|)). Raises ValueError for
    non-positive steps, growth below 1, a negative or boolean cooldown."""

    def __init__(self, t0: float, t_end: float, dt0: float, dt_max: float, dt_min: float, growth: float = 1.5,
                 easy_iterations: int = 4, cooldown: int = 0, tolerance: float = 1e-12):
        for name, v in (("dt0", dt0), ("dt_min", dt_min), ("dt_max", dt_max)):
            if not v > 0:
                raise ValueError(f"{name} must be positive, got {v!r}")
        if not growth >= 1:
            raise ValueError(f"growth must be at least 1, got {growth!r}")
        if isinstance(cooldown, bool) or not (isinstance(cooldown, (int, np.integer)) and cooldown >= 0):
            raise ValueError(f"cooldown must be an integer >= 0 (steps), got {cooldown!r}")
        self.t, self.t_end = float(t0), float(t_end)
        self.dt = min(dt0, dt_max, t_end - t0)
        self.dt_min, self.dt_max = dt_min, dt_max
        self.growth, self.easy_iterations, self.cooldown = growth, easy_iterations, int(cooldown)
        self.clean = int(cooldown)  # steps in a row without a cut-back
        self._tol = tolerance * max(1.0, abs(self.t_end))

    @property
    def done(self) -> bool:
        return self.t >= self.t_end - self._tol

    def next_time(self) -> float:
        """The end of the next step: t + dt, or t_end where less than a fifth of a step would be left."""
        t_new = min(self.t + self.dt, self.t_end)
        return self.t_end if self.t_end - t_new < 0.2 * self.dt else t_new

    def next_step(self) -> float:
        """The next step's size: ``next_time() - t``, computed as a size (a time integrator adds it
        to its own t)."""
        h = min(self.dt, self.t_end - self.t)
        return self.t_end - self.t if self.t_end - self.t - h < 0.2 * h else h

    def cut_back(self, h: float) -> bool:
        """The step of size h failed: halve it, if that keeps it at dt_min or more (True)."""
        half = 0.5 * h
        if half < self.dt_min:
            return False
        self.dt = half
        return True

    def accept(self, t_new: float, iterations: int, cutbacks: int):
        """The step to t_new converged in ``iterations`` Newton iterations after ``cutbacks``."""
        self.t = t_new
        self.clean = 0 if cutbacks else self.clean + 1
        if iterations <= self.easy_iterations and self.clean >= self.cooldown:
            self.dt = min(self.dt * self.growth, self.dt_max)


class SecantPredictor:
    """Newton's start for the next load level: the linear extrapolation of the last two converged
    states (t, dofs); the last state alone after one; ``guess`` before any.

    ``converged_start``: the dofs of a known equilibrium at t0 (e.g. the unloaded state), used
    with the first converged step; the current guess may differ from it."""

    def __init__(self, t0: float, guess: np.ndarray, converged_start: np.ndarray | None = None):
        self.guess = np.array(guess, copy=True)
        self.states = [] if converged_start is None else [(t0, np.array(converged_start, copy=True))]

    def predict(self, t_new: float, converged_before: bool) -> np.ndarray:
        if not converged_before:
            return self.guess
        if len(self.states) >= 2:
            (ta, ua), (tb, ub) = self.states[-2:]
            return ub + (t_new - tb) / (tb - ta) * (ub - ua)
        return self.states[-1][1]

    def last(self, converged_before: bool) -> np.ndarray:
        """The state to go back to after a failed step."""
        return self.states[-1][1] if converged_before else self.guess

    def add(self, t: float, dofs: np.ndarray):
        self.states = (self.states + [(t, np.array(dofs, copy=True))])[-2:]
