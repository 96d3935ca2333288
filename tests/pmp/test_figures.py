"""The comparison's figures (issue 12.13): no legend covers a curve, every panel has its axis
labels (Fig. 15's top row too), and the spikes at the period boundaries (r = 0, u held at
u_min = 0 V, the platform at its remanence) are marked where they are."""
from types import SimpleNamespace

import matplotlib
import numpy as np
import pytest

from cosim import Scenario, run
from fmus.pmp_model import DT
from pmp import figures
from pmp.experiments import CONTROLLERS, FIG15, FREQUENCIES, tracking_file
from pmp.paper import SCENARIOS

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (after use("Agg"))


def _recording(f, periods=3, rest=0.43, signals=("r", "plant.y", "platform.u", "platform.y",
                                                 "model.w", "model.y")):
    """A run whose y stays `rest` above r (the remanence, or more for a controller that lags)."""
    t = np.arange(int(periods / f / DT)) * DT
    r = 18 - 18 * np.cos(2 * np.pi * f * t)
    return SimpleNamespace(t=t, signals={s: r + (rest if s.endswith("y") else 0) for s in signals})


@pytest.fixture(scope="module")
def drawn():
    cmp = SimpleNamespace(recordings={}, rows=[])
    for f in FREQUENCIES:
        cmp.recordings[("table1", f)] = _recording(f)
        for wave, table in (("sine", 2), ("triangle", 3)):
            for n, c in enumerate(CONTROLLERS):
                cmp.recordings[(wave, f, c)] = _recording(f, rest=1.5 if c == "icc" else 0.43)
                cmp.rows.append(dict(table=table, frequency_hz=f, method=c,
                                     max_error_percent=1.0 + n, rms_error_um=0.1 * (n + 1)))
    for name in FIG15:
        for c in CONTROLLERS:
            cmp.recordings[(name, c)] = _recording(1.0, periods=1)
    out = figures.draw(plt, cmp)
    for fig, _ in out:
        fig.canvas.draw()
    yield dict((name, fig) for fig, name in out)
    plt.close("all")


def test_every_figure_is_drawn(drawn):
    assert sorted(drawn) == sorted(figures.NAMES)


def test_no_legend_covers_an_axes(drawn):
    for name, fig in drawn.items():
        assert all(ax.get_legend() is None for ax in fig.axes), name
        assert len(fig.legends) == 1, name
        box = fig.legends[0].get_window_extent()
        for ax in fig.axes:
            assert not box.overlaps(ax.get_window_extent()), (name, ax.get_title())


def test_every_panel_has_axis_labels_and_fig15_top_row_too(drawn):
    for name, fig in drawn.items():
        for ax in fig.axes:
            assert ax.get_ylabel(), (name, ax.get_title())
            if name != "fig12_indices.png":  # bars: the x ticks are the frequencies
                assert ax.get_xlabel(), (name, ax.get_title())
    top = [ax for ax in drawn["fig15_damped.png"].axes if ax.get_ylabel() == "y [µm]"]
    assert len(top) == 2 and all(ax.get_xlabel() == "t [s]" for ax in top)


def test_tracking_figures_mark_the_remanence_spikes(drawn):
    for name in ("fig11_tracking_sine.png", "fig13_tracking_triangle.png"):
        labels = [t.get_text() for t in drawn[name].legends[0].get_texts()]
        assert any("u_min = 0 V" in t and "remanence" in t for t in labels), labels


def test_the_marks_are_at_the_remanence_not_at_a_lagging_controller(drawn):
    rem = figures.remanence()
    assert 0.40 < rem < 0.46  # the default platform's remanent displacement at u = 0 V
    for ax in drawn["fig11_tracking_sine.png"].axes:
        (marks,) = [line for line in ax.get_lines() if line.get_marker() == "v"]
        assert len(marks.get_ydata()) >= 1 and np.allclose(marks.get_ydata(), -0.43), ax.get_title()


def test_remanence_marks_sit_on_the_spikes_of_a_real_run(fmu_dir):
    # 100 Hz sine, IBW+PID: at every period boundary after the first the error is the remanence
    sc = Scenario.load(SCENARIOS / tracking_file("sine", 100, "ibw_pid"), build_dir=fmu_dir)
    res = run(sc, progress=False)
    k0 = int(round(0.01 / DT))
    t, e = figures.remanence_marks(res, 100, k0)
    assert len(t) == 6 and np.allclose(t, [0.01, 0.02, 0.03, 0.04, 0.05, 0.06], atol=6 * DT)
    assert np.all((e > -0.5) & (e < -0.35)), e  # about -0.43 um
    full = res.signals["r"][k0:] - res.signals["plant.y"][k0:]
    assert e.min() <= np.quantile(full, 0.02) + 0.05  # the marks are at the low spikes


def test_figures_are_written_whole_and_alone(tmp_path):
    """figures() writes each PNG through atomic_open: whole files, no temporary left beside them."""
    cmp = SimpleNamespace(recordings={(name, c): _recording(1.0, periods=1)
                                      for name in FIG15 for c in CONTROLLERS}, rows=[])
    written = figures.figures(cmp, tmp_path / "out")
    assert [p.name for p in written] == ["fig15_damped.png"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["fig15_damped.png"]
    assert written[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_comparison_is_one_unit_with_its_figures(tmp_path, monkeypatch):
    """comparison.csv and the figures are staged and switched together; comparison.json lists
    each with its digest; a failed write keeps the earlier comparison; a figure the new one does
    not draw is removed (issue 20.1-2)."""
    import errno
    import hashlib
    import json

    from fmus.pmp_model.files import WriteError
    from pmp.paper import Comparison, write_results
    cmp = Comparison.__new__(Comparison)  # the writing only: nothing is run
    cmp.recordings = {(name, c): _recording(1.0, periods=1) for name in FIG15 for c in CONTROLLERS}
    cmp.rows, cmp.monte_carlo = [{"table": 1, "method": "rbw", "rms_error_um": 0.1}], None
    write_results(cmp, tmp_path)
    doc = json.loads((tmp_path / "comparison.json").read_text())
    png = (tmp_path / "fig15_damped.png").read_bytes()
    assert doc["files"]["fig15_damped.png"]["sha256"] == hashlib.sha256(png).hexdigest()
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    (tmp_path / ".fig15_damped.png.k1ll3d.tmp").write_bytes(b"half")  # a killed writer's

    def full_disk(fig, *a, **kw):
        raise OSError(errno.ENOSPC, "No space left on device")
    with monkeypatch.context() as m:
        m.setattr(matplotlib.figure.Figure, "savefig", full_disk)
        cmp.rows = [{"table": 1, "method": "rbw", "rms_error_um": 0.2}]
        with pytest.raises(WriteError, match=(rf"^{tmp_path}/fig15_damped.png: No space left on "
                                              r"device; the earlier comparison's .* is kept")):
            write_results(cmp, tmp_path)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before  # no temp left
    cmp.recordings = {}  # a comparison without Fig. 15: the earlier figure goes
    write_results(cmp, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["comparison.csv", "comparison.json"]
