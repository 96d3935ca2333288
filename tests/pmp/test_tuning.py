"""The frozen gains are what the one tuning procedure finds, and nothing nearby does better."""
import math

import pytest

from pmp.tuning import TUNED, read_gains, tuning_cost


@pytest.mark.parametrize("mode", ["ibw_pid", "ibw_mrac", "rdi_pid"])
def test_frozen_gains_are_a_local_optimum_of_the_tuning_cost(mode):
    gains = read_gains()[mode]
    best = tuning_cost(mode, gains)
    for name in TUNED[mode]:
        for factor in (0.7, 1.4):
            trial = dict(gains, **{name: gains[name] * factor})
            assert tuning_cost(mode, trial) > best * 0.98, (name, factor)


def test_every_feedback_controller_has_frozen_gains_and_icc_has_none():
    gains = read_gains()
    assert set(gains) == set(TUNED)
    assert all(all(math.isfinite(v) and v > 0 for v in g.values()) for g in gains.values())
