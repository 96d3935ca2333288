"""`pmp sweep`'s figures from the table's columns (pmp.sweep.figures, issue 19.3) are the PNGs the
row-by-row code drew (kept here as the reference): the same data in every panel and grid cell."""
import math

import numpy as np
import pytest

from engine import sweep as sw
from fmus.pmp_model.files import StagedFiles
from pmp import sweep as ps


def figures_row_by_row(staged, tag, rows, cols, grids):
    """pmp.sweep.figures as it was before (main d6068bd): a pass over the rows per panel and per
    grid point."""
    import matplotlib  # why: as pmp.sweep
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # why: the same
    written = {}
    ok = [r for r in rows if not r["error"]]
    labels = sorted({r["controller"] for r in ok}) or [""]
    for metric in cols:
        fig, axes = plt.subplots(1, len(labels), figsize=(3.6 * len(labels) + 1, 3.2),
                                 squeeze=False)
        for ax, label in zip(axes[0], labels):
            x = np.array([r[metric] for r in ok if r["controller"] == label], dtype=float)
            ax.hist(x[np.isfinite(x)], bins=min(40, max(5, len(x) // 10)), color="tab:blue")
            ax.set_title(label or "runs", fontsize=9)
            ax.set_xlabel(metric)
        axes[0][0].set_ylabel("runs")
        written[f"hist_{metric}"] = ps._stage(fig, staged, f"hist_{metric}{tag}.png", plt)
        if len(grids) == 2:
            gx, gy = grids
            z = np.full((len(gy.values), len(gx.values)), np.nan)
            for i, vy in enumerate(gy.values):
                for j, vx in enumerate(gx.values):
                    vals = [r[metric] for r in ok if np.isclose(r[gx.name], vx)
                            and np.isclose(r[gy.name], vy)]
                    z[i, j] = np.mean(vals) if vals else np.nan
            fig, ax = plt.subplots(figsize=(5.5, 4.2))
            im = ax.pcolormesh(gx.values, gy.values, z, shading="nearest")
            fig.colorbar(im, ax=ax, label=metric)
            ax.set_xlabel(gx.name)
            ax.set_ylabel(gy.name)
            written[f"heatmap_{metric}"] = ps._stage(fig, staged, f"heatmap_{metric}{tag}.png",
                                                     plt)
    return written


def _grid_rows(grids, draws):
    """Rows of a 2-D grid sweep with draws per point, two controllers, a few failed runs (no
    metrics) and a NaN; the grid point (1, 2) has no run without an error."""
    rng = np.random.default_rng(3)
    gx, gy = grids
    rows = []
    for vy in gy.values:
        for vx in gx.values:
            for k in range(draws):
                i = len(rows)
                bad = (vx, vy) == (gx.values[1], gy.values[2]) or i % 11 == 0
                rms = math.nan if i == 5 else float(rng.normal(vx * vy, 0.1))
                rows.append({"index": i, gx.name: vx + 1e-12 * (k % 2), gy.name: vy,
                             "controller": ("pid", "ibw_mrac")[k % 2], "engine": "fast",
                             "rms_um": math.nan if bad else rms,
                             "max_percent": math.nan if bad else float(rng.uniform(1, 9)),
                             "passed": not bad, "shortfalls": "",
                             "error": "ValueError: x" if bad else "", "wall_s": 0.01})
    return rows


@pytest.mark.parametrize("grid, text", [(True, False), (False, False), (True, True)])
def test_figures_are_the_row_by_row_pngs(tmp_path, grid, text):
    grids = ([sw.parse_grid("plant.d=1.0:1.2:3"), sw.parse_grid("controller.mu=2:8:4")]
             if grid else [])
    rows = _grid_rows([sw.parse_grid("plant.d=1.0:1.2:3"),
                       sw.parse_grid("controller.mu=2:8:4")], 9)
    if text:  # a failed run's metric that is no number: left out, as before
        rows = [{**r, "max_percent": "n/a"} if r["error"] else r for r in rows]
    pngs = {}
    for name, fn in (("new", ps.figures), ("old", figures_row_by_row)):
        (tmp_path / name).mkdir()
        with StagedFiles(tmp_path / name) as st:
            written = fn(st, "", rows, ["rms_um", "max_percent"], grids)
            pngs[name] = {k: st.path(n).read_bytes() for k, n in written.items()}
    assert sorted(pngs["new"]) == sorted(
        ["hist_rms_um", "hist_max_percent"] + (["heatmap_rms_um", "heatmap_max_percent"]
                                               if grid else []))
    assert pngs["new"] == pngs["old"]


def test_floats_selects_as_np_array_of_the_selected_values():
    mask = np.array([True, False, True, True, False])
    for values in ([1.5, "n/a", 2, None, "1,5"], [1.5, 2.5, True, None, 4]):
        got = ps._floats(values)(mask)
        assert got.dtype == float and got.tolist()[:2] == [1.5, float(values[2])]
        assert np.isnan(got[2]) and len(got) == 3


def test_grid_means_are_the_mean_at_each_point_nan_where_none():
    x = np.array([1.0, 2.0, 4.0, 8.0, math.nan])
    at_x = [np.array([1, 1, 0, 0, 0], bool), np.array([0, 0, 1, 1, 1], bool)]
    at_y = [np.array([1, 0, 1, 0, 0], bool), np.array([0, 1, 0, 1, 0], bool),
            np.array([0, 0, 0, 0, 0], bool)]
    z = ps._grid_means(x, at_x, at_y)
    assert z[:2].tolist() == [[1.0, 4.0], [2.0, 8.0]] and np.isnan(z[2]).all()
