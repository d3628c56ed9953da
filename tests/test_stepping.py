"""``fenform.stepping``: the step rule every driver shares, on a stand-in solve whose outcome is
scripted, so the step sequence is known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from fenform.stepping import SecantPredictor, StepController


def _march(control, outcomes):
    """Steps with scripted outcomes: an int is a converged step's Newton iterations, None a
    failure. Returns [(t, dt_next)] of the converged steps, or the step size that could not be
    halved."""
    out, cut = [], 0
    for o in outcomes:
        if control.done:
            break
        t_new = control.next_time()
        if o is None:
            cut += 1
            if not control.cut_back(t_new - control.t):
                return out, t_new - control.t
            continue
        control.accept(t_new, o, cut)
        cut = 0
        out.append((t_new, control.dt))
    return out, None


def test_growth_cut_back_and_no_sliver():
    """dt0 0.25: an easy step grows dt by 1.5 (0.375), a failure halves it (0.1875), a hard step
    keeps it, easy ones grow it again; the last step ends at t_end. A step of 0.48 from 0.48
    would leave a sliver of 0.04 (below a fifth of the step): it takes the rest instead."""
    c = StepController(0.0, 1.0, 0.25, 0.5, 0.01, growth=1.5, easy_iterations=4)
    steps, stuck = _march(c, [3, None, 6, 3, 3, 3])
    assert stuck is None and c.done
    assert [s[0] for s in steps] == pytest.approx([0.25, 0.4375, 0.625, 0.90625, 1.0])
    assert [s[1] for s in steps][:4] == pytest.approx([0.375, 0.1875, 0.28125, 0.421875])
    c = StepController(0.0, 1.0, 0.48, 0.48, 0.01, growth=1.0)
    steps, _ = _march(c, [1, 1, 1])
    assert [s[0] for s in steps] == [0.48, 1.0]


def test_cut_back_stops_at_dt_min_and_cooldown_delays_growth():
    """Halving below dt_min is refused with the step unchanged; with cooldown 2 an easy step
    grows dt only after two steps in a row without a cut-back."""
    c = StepController(0.0, 1.0, 0.1, 0.1, 0.04)
    assert c.cut_back(0.1) and c.dt == pytest.approx(0.05)
    assert not c.cut_back(0.05) and c.dt == pytest.approx(0.05)
    c = StepController(0.0, 10.0, 1.0, 8.0, 0.01, growth=2.0, easy_iterations=4, cooldown=2)
    c.accept(1.0, 2, cutbacks=1)  # converged after a cut-back: the count starts afresh
    assert c.dt == 1.0
    c.accept(2.0, 2, cutbacks=0)
    assert c.dt == 1.0  # one clean step: not yet
    c.accept(3.0, 2, cutbacks=0)
    assert c.dt == 2.0
    assert c.next_step() == pytest.approx(c.next_time() - c.t)
    with pytest.raises(ValueError, match="cooldown"):
        StepController(0.0, 1.0, 0.1, 0.1, 0.01, cooldown=True)
    with pytest.raises(ValueError, match="dt_min"):
        StepController(0.0, 1.0, 0.1, 0.1, 0.0)


def test_secant_predictor_extrapolates_linearly():
    p = SecantPredictor(0.0, np.array([9.0]), converged_start=np.array([0.0]))
    assert p.predict(0.5, converged_before=False)[0] == 9.0
    p.add(0.5, np.array([1.0]))
    assert p.predict(1.0, converged_before=True)[0] == pytest.approx(2.0)
    assert p.last(converged_before=True)[0] == 1.0
