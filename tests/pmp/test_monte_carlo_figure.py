"""The Monte Carlo figure of `pmp compare` (pmp.sweep.MonteCarlo.figure) says the study's spread,
not a fixed one (scenarios/robustness/monte_carlo.toml, spread)."""
import pytest

from pmp import sweep


@pytest.mark.parametrize("spread, said", [(0.10, "±10 %"), (0.05, "±5 %"), (0.025, "±2.5 %")])
def test_figure_title_names_the_studys_spread(spread, said, tmp_path, monkeypatch):
    mc = sweep.MonteCarlo.__new__(sweep.MonteCarlo)  # the figure only: no study is run
    mc.study = {"plants": 2, "spread": spread, "frequencies": [10], "controllers": ["icc"]}
    mc.rows = [{"controller": "icc", "frequency_hz": 10, "rms_um": r, "error": ""}
               for r in (0.1, 0.2)]
    titles = []

    def keep_title(fig, staged, name, plt):
        titles.append(fig.get_suptitle())
        plt.close(fig)
        return name

    monkeypatch.setattr(sweep, "_stage", keep_title)
    mc.figure(None, "mc.png")
    assert titles == [f"Robustness: RMS error over plants within {said} of nominal"]
