"""The inverse creep feed-forward (docs/model.md, "Creep compensation"): off by default (the
controllers' samples to the bit), exact against the plant's own creep modes, refused when it
cannot be stable, and what it buys a feed-forward loop on a creeping stage."""
import numpy as np
import pytest

from fmus.pmp_model import DT, Controller, CreepInverse, RBWPlant, simulate_closed_loop
from fmus.pmp_model.plant import plant_measure, plant_step

MODES3 = dict(creep_gain=0.04, creep_tau=0.3, creep_gain2=0.02, creep_tau2=0.03,
              creep_gain3=0.01, creep_tau3=0.003)
R = 18 - 18 * np.cos(2 * np.pi * 5 * np.arange(6000) * DT) + 3 * np.sin(np.arange(6000) * 0.2)


@pytest.mark.parametrize("mode", range(6))
def test_no_creep_is_the_controller_without_it_to_the_bit(mode):
    gains = dict(kp=0.3, ki=800.0, kd=1e-5, mu=2.0, fn=1300.0, zeta=0.6)
    zero = dict(creep_gain=0.0, creep_tau=0.5, creep_gain2=0.0, creep_gain3=0.0)
    outs = [simulate_closed_loop(RBWPlant.from_parameters(**MODES3),
                                 Controller.from_parameters(mode=mode, **gains, **extra), R)
            for extra in ({}, zero)]
    for k in ("y", "u", "e", "ym", "kc"):
        assert np.array_equal(outs[0][k], outs[1][k]), k


@pytest.mark.parametrize("modes", [1, 2, 3])
def test_the_plants_modes_on_the_inverse_give_back_its_input(modes):
    """w[k] + c[k+1] = v[k], c the plant's own creep update (plant_step) run on w, to rounding."""
    names = list(MODES3)[:2 * modes]
    creep = {n: MODES3[n] for n in names}
    inv = CreepInverse(**creep)
    plant = RBWPlant.from_parameters(alpha=0.0, d=1.0, u_min=-100.0, **creep)  # w = u: H stays 0
    args = plant.kernel_arguments()
    v = R.tolist()
    worst = 0.0
    for k in range(len(v)):
        w = inv.step(v[k])
        plant_step(*args, w)
        c = args[5][0] + args[5][2] + args[5][3]  # the plant's creep at k+1
        worst = max(worst, abs(w + c - v[k]))
        assert inv.s == [args[5][0], args[5][2], args[5][3]]  # the very states, to the bit
    assert worst < 1e-12 and max(abs(x) for x in inv.s) > 0.1  # it did creep


def test_icc_on_a_creeping_stage_tracks_the_step_without_the_creep():
    """A static stage (no hysteresis) with two creep modes: ICC alone leaves the creep (6 % of
    the step); with the identified modes compensated it holds the step within 2 nm after 20 ms."""
    creep = {n: MODES3[n] for n in list(MODES3)[:4]}
    stage = dict(alpha=0.0, d=1.0, **creep)
    r = np.full(30000, 20.0)
    ys = [simulate_closed_loop(RBWPlant.from_parameters(**stage),
                               Controller.from_parameters(mode="icc", d=1.0, alpha=0.0, **c), r)["y"]
          for c in ({}, creep)]
    assert ys[0][-1] == pytest.approx(20.0 * 1.06, rel=1e-3)  # gains 0.04 + 0.02, settled
    # what is left is G lagging the slowly falling w (its group delay): nm, not um
    assert np.max(np.abs(ys[1][200:] - 20.0)) < 2e-3 and abs(ys[1][-1] - 20.0) < 1e-7


def test_an_inverse_that_cannot_be_stable_is_refused_in_one_line():
    with pytest.raises(ValueError, match=r"creep_gain = -1.2: the inverse creep would be unstable"):
        CreepInverse(creep_gain=-1.2, creep_tau=0.1)
    with pytest.raises(ValueError, match="creep_gain2"):  # a mode needs the one before it
        Controller.from_parameters(creep_gain2=0.01)
    assert max(abs(CreepInverse(creep_gain=-0.5, creep_tau=0.1).poles())) < 1.0


def test_the_state_saves_and_restores():
    c = Controller.from_parameters(mode="icc", **MODES3)
    for x in R[:500].tolist():
        c.step(x, x)
    saved = c.get_state()
    tail = [c.step(x, x) for x in R[500:900].tolist()]
    c.reset()
    c.set_state(saved)
    assert [c.step(x, x) for x in R[500:900].tolist()] == tail
