"""What a sweep run reuses or skips gives the very numbers of the plain path: the noise drawn only
as far as a run needs, the plant made without its constructor's noise draw, and the per-structure
layout (plan, loop, filled buffer) shared by the runs of one scenario."""
import numpy as np
import pytest

from cosim import Scenario
from cosim.cli import apply_overrides
from engine import fast, models
from engine import sweep as sw
from fmus.pmp_model import RBWPlant
from fmus.pmp_model.plant import NOISE_BLOCK, noise_block, noise_samples

from .test_fast import RIG, SCENARIOS


@pytest.mark.parametrize("k0,n", [(0, 1), (0, 602), (0, NOISE_BLOCK), (0, NOISE_BLOCK + 1),
                                  (NOISE_BLOCK - 1, 2), (5000, 2 * NOISE_BLOCK), (123, 0)])
def test_noise_samples_are_the_whole_blocks_cut(k0, n):
    b0, b1 = k0 // NOISE_BLOCK, max(k0 // NOISE_BLOCK + 1, (k0 + n - 1) // NOISE_BLOCK + 1)
    whole = np.concatenate([noise_block(7, b) for b in range(b0, b1)])
    cut = whole[k0 - b0 * NOISE_BLOCK:][:n]
    got = noise_samples(7, k0, n)
    assert got.shape == (n,) and np.array_equal(got, cut)


@pytest.mark.parametrize("extras", [{}, {"noise_std": 0.0}, RIG, {**RIG, "noise_std": 0.5}])
def test_the_plant_without_its_constructor_noise_draw_is_the_plant(extras):
    params = {"d": 1.1, "zeta": 0.2, **extras}
    m = RBWPlant.from_parameters(**params)
    args, seed = models._plant(params)
    assert len(args) == len(m.kernel_arguments())
    for a, b in zip(args, m.kernel_arguments()):
        assert np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    assert seed == (m.extras.noise_seed if m.extras.noise_std > 0 else None)
    noise = models.noise(seed, 5) if seed is not None else np.zeros(5)
    assert models.initial_y(args, noise) == m.output()


def test_a_bad_noise_std_is_still_refused_with_the_plant_message():
    with pytest.raises(ValueError, match="noise_std"):
        models._plant({"noise_std": -0.1})


def test_runs_sharing_a_layout_equal_fresh_runs(fmu_dir):
    sc = Scenario.load(SCENARIOS / "tracking" / "sine_100hz_ibw_mrac.toml", build_dir=fmu_dir)
    runs = sw.plan(sc, [sw.parse_grid("controller.mode=2:3:2")], 3,
                   [sw.parse_vary("reference.amplitude=uniform(12,18)"),
                    sw.parse_vary("plant.noise_std=uniform(0,0.02)")], seed=4)
    shared = sw.run_batch(sc, runs, "fast", sw.METRICS)
    for run, row in zip(runs, shared):
        fast._layouts.clear()  # each run builds its plan, loop and buffer from scratch
        variant = apply_overrides(sc, run.values)
        res = fast.run(variant, record="all")
        x = variant.expect[0]
        m = res.metrics(x.actual, x.desired, error=x.error, span=x.span,
                        skip=variant.skip_seconds(x))
        assert (row["max_percent"], row["rms_um"], row["max_abs_um"]) == \
            (m.max_percent, m.rms_um, m.max_abs_um)
        assert row["passed"] == (not res.check()) and not row["error"]
    assert len({r["rms_um"] for r in shared}) == len(shared)
