"""The finger's mechanics, pinned against the values of vtp's first physics step (velocity motors as joint
friction, 0.005 N m), which the current step must keep within a stated tolerance (vtp/sim/behaviour.py).

Both steps are checked: the reference (``reference_step``: what benchmarks/bench_sim.py measures the new step
against) and the default (Dahl's joint friction, 0.006 N m, no constraint rows: 3x faster per step).
The recorded values were measured with the reference step on vtp's code before the change.
"""

from __future__ import annotations

import numpy as np
import pytest

from vtp.sim.behaviour import kick_decay, pressed_force, reference_step, rest_shape, ring_down
from vtp.sim.config import SimConfig

# --- recorded with the motors' friction (reference_step), and the tolerances ---
RING_DOWN_S = 9.63  # s until every joint stays within 0.05 rad of straight (default step: 9.94 s)
RING_DOWN_TOLERANCE = 0.15  # relative
# max |q| (rad) in each 0.5 s after the release: the motors' friction makes it fall about linearly
RING_ENVELOPE = [0.253, 0.2404, 0.242, 0.2401, 0.233, 0.2081, 0.1951, 0.1837, 0.1734, 0.1552, 0.1463, 0.1374,
                 0.1285, 0.1105, 0.1016, 0.093, 0.0846, 0.0684, 0.0606, 0.0528, 0.0445, 0.0302, 0.0229, 0.0161,
                 0.0091, 0.0036, 0.0036, 0.0036, 0.0036, 0.0036]
ENVELOPE_TOLERANCE = 0.025  # rad, a tenth of the first swing (default step: 0.019 at most, in the tail)
# rest shape under gravity tilted by 15 degrees: flexion joints bend, adduction joints stay at 0
REST_SHAPE = [-0.09558, 0.0, -0.05678, 0.0, -0.03555, 0.0, -0.01914, 0.0, -0.01394, 0.0, -0.01002, 0.0,
              -0.00814, 0.0, 0.00041, 0.0, 0.0002, 0.0, 0.00159, 0.0]
# rad per joint: joint_friction / stiffness, the band within which the motors' friction holds a joint
# (default step: 0.0045 at most)
REST_TOLERANCE = 0.01
PRESSED_LINK, PRESSED_FORCE_N = 16, 0.22641  # the one link that touches the box's edge, and its force
PRESSED_TOLERANCE = 0.10  # relative: the friction of the bent joints can hold about a tenth of the torques
# (default step: +3.0%)

# rad/s, the peak joint speed 2 s after a zig-zag kick: (3 rad/s, 10 rad/s) -> reference 0.37 and 2.30 (default
# step: 0.48, 2.48); Dahl's law driven by each step's own speed kept the mode going at 29.3 for both
KICKS = {3.0: 1.0, 10.0: 5.0}

STEPS = {"reference": reference_step(SimConfig()), "default": SimConfig()}


@pytest.mark.parametrize("step", STEPS)
def test_ring_down_after_a_release(step):
    measured = ring_down(STEPS[step])
    assert abs(measured["seconds"] - RING_DOWN_S) <= RING_DOWN_TOLERANCE * RING_DOWN_S, measured["seconds"]
    np.testing.assert_allclose(measured["amplitude"], RING_ENVELOPE, rtol=0, atol=ENVELOPE_TOLERANCE)


@pytest.mark.parametrize("step", STEPS)
def test_rest_shape_under_gravity(step):
    np.testing.assert_allclose(rest_shape(STEPS[step]), REST_SHAPE, rtol=0, atol=REST_TOLERANCE)


@pytest.mark.parametrize("step", STEPS)
def test_force_of_a_pressed_link_on_a_fixed_box(step):
    force = pressed_force(STEPS[step])
    assert np.nonzero(force)[0].tolist() == [PRESSED_LINK], force
    assert force[PRESSED_LINK] == pytest.approx(PRESSED_FORCE_N, rel=PRESSED_TOLERANCE)


@pytest.mark.parametrize("step", STEPS)
@pytest.mark.parametrize("kick", KICKS)
def test_a_kick_of_the_fastest_mode_dies_out(step, kick):
    assert kick_decay(STEPS[step], kick) < KICKS[kick]


def test_the_reference_step_is_vtps_first_step():
    cfg = reference_step(SimConfig())
    assert (cfg.finger.friction_model, cfg.finger.joint_friction) == ("motor", 0.005)
    assert SimConfig().finger.friction_model == "dahl"  # the reference is a copy: the default is untouched
