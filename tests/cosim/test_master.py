"""The master on the fixture FMUs: step order, recording alignment, types, status, files."""
import importlib.metadata
import json
import logging
import math
import os
import pickle
import signal
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from tests.cosim.fixtures.cosim_fixtures import LOOP_WIRING, loop_text

from cosim import FMUError, Master, Scenario, run
from cosim.fmu import read_model_info
from cosim.progress import Progress

H = 1e-4



@pytest.fixture
def scenario(tmp_path, fmus):
    fmu_dir = fmus["cosim_fx_plant"].parent

    def make(text, name="x.toml"):
        path = tmp_path / name
        path.write_text(text)
        return Scenario.load(path, build_dir=fmu_dir)
    return make


def sampled_loop(n, kp, kff, kpre, tau, gain, freq, jacobi=False):
    """The loop by hand: u[k] = kff r[k] + kpre (r[k+1] - r[k]) + kp (r[k] - y[k]);
    y[k+1] = a y[k] + gain (1 - a) u (u[k], or u[k-1] with Jacobi)."""
    t = np.arange(n + 1) * H
    r = 18 * np.sin(2 * np.pi * freq * t - np.pi / 2) + 18
    a = math.exp(-H / tau)
    y = np.zeros(n + 1)
    u = np.zeros(n)
    for k in range(n):
        u[k] = kff * r[k] + kpre * (r[k + 1] - r[k]) + kp * (r[k] - y[k])
        held = (u[k - 1] if k > 0 else 0.0) if jacobi else u[k]
        y[k + 1] = a * y[k] + gain * (1 - a) * held
    return r[:n], r[1:n + 1], u, y[:n]


P = dict(kp=0.5, kff=1.0, kpre=0.3, tau=1e-3, gain=0.8, freq=100.0)


def test_gauss_seidel_is_sampled_data_order(scenario):
    sc = scenario(loop_text(duration=0.05, gain=0.8))
    res = run(sc)
    r, r_next, u, y = sampled_loop(500, **P)
    s = res.signals
    assert res.n == 500 and res.complete
    np.testing.assert_allclose(res.t, np.arange(500) * H)
    np.testing.assert_allclose(s["r"], r, atol=1e-12)
    np.testing.assert_allclose(s["controller.r"], r, atol=1e-12)
    np.testing.assert_allclose(s["controller.r_next"], r_next, atol=1e-12)
    np.testing.assert_allclose(s["controller.u"], u, atol=1e-10)
    np.testing.assert_allclose(s["plant.u"], u, atol=1e-10)
    np.testing.assert_allclose(s["plant.y"], y, atol=1e-10)
    np.testing.assert_allclose(s["controller.e"], r - y, atol=1e-10)
    np.testing.assert_array_equal(s["controller.y"], s["plant.y"])


def test_jacobi_delays_the_plant_input(scenario):
    res = run(scenario(loop_text(duration=0.05, gain=0.8, algorithm="jacobi")))
    r, r_next, u, y = sampled_loop(500, **P, jacobi=True)
    np.testing.assert_allclose(res.signals["controller.u"], u, atol=1e-10)
    np.testing.assert_allclose(res.signals["plant.y"], y, atol=1e-10)
    # the plant input shows the value it was given at step k: u[k-1]
    np.testing.assert_allclose(res.signals["plant.u"][1:], u[:-1], atol=1e-10)


def test_listed_order_is_the_stepping_order(scenario):
    """Plant listed first: at step k it holds u[k-1]; the controller, stepped after it, then
    reads the newest y, the plant's state at the end of that step (y[k+1])."""
    text = loop_text(duration=0.05, gain=0.8)
    c0, p0 = text.index("[[fmu]]"), text.index("[[fmu]]", text.index("[[fmu]]") + 1)
    c1 = text.index("[[connection]]")
    swapped = text[:c0] + text[p0:c1] + text[c0:p0] + text[c1:]
    res = run(scenario(swapped))
    n, a = 500, math.exp(-H / P["tau"])
    r = 18 * np.sin(2 * np.pi * P["freq"] * np.arange(n + 1) * H - np.pi / 2) + 18
    y, u = np.zeros(n + 1), np.zeros(n)
    for k in range(n):
        y[k + 1] = a * y[k] + P["gain"] * (1 - a) * (u[k - 1] if k else 0.0)
        u[k] = P["kff"] * r[k] + P["kpre"] * (r[k + 1] - r[k]) + P["kp"] * (r[k] - y[k + 1])
    np.testing.assert_allclose(res.signals["plant.y"], y[:n], atol=1e-10)
    np.testing.assert_allclose(res.signals["controller.u"], u, atol=1e-10)
    np.testing.assert_allclose(res.signals["controller.y"], y[1:], atol=1e-10)
    np.testing.assert_allclose(res.signals["plant.u"][1:], u[:-1], atol=1e-10)


PROBE = """
duration = 0.002
record = ["*"]
[[fmu]]
name = "probe"
path = "CosimFxProbe.fmu"
{timing}
[fmu.parameters]
threshold = 10.0
offset = 3
n_in = 4
{more}
[reference]
kind = "step"
initial = 0.0
final = 18.0
time = 0.0005
to = "probe.x"
"""


def test_alignment_feedthrough_row_k_state_row_k_plus_1(scenario):
    res = run(scenario(PROBE.format(timing="", more="")))
    s = res.signals
    r = s["r"]
    np.testing.assert_array_equal(s["probe.x"], r)
    np.testing.assert_array_equal(s["probe.echo"], r)  # depends on x: row k
    np.testing.assert_array_equal(s["probe.prev"][1:], r[:-1])  # depends on nothing: row k+1
    assert s["probe.prev"][0] == 0.0  # its value after initialization
    np.testing.assert_array_equal(s["probe.flag"], (r > 10.0).astype(float))  # Boolean
    np.testing.assert_array_equal(s["probe.n_out"], 7.0)  # Integer: n_in + offset
    np.testing.assert_array_equal(s["probe.n_in"], 4.0)  # unconnected input, held
    np.testing.assert_array_equal(s["probe.steps"], np.arange(res.n))  # local, state after step
    assert res.metadata["alignment"]["probe.prev"] == "k+1"
    assert res.metadata["alignment"]["probe.echo"] == "k"


def test_alignment_override(scenario):
    res = run(scenario(PROBE.format(timing='output_timing = { echo = "state" }', more="")))
    s = res.signals
    np.testing.assert_array_equal(s["probe.echo"][1:], s["r"][:-1])


def test_parameters_of_every_type(scenario):
    res = run(scenario(PROBE.format(timing="", more='enabled = false\nlabel = "other"')))
    np.testing.assert_array_equal(res.signals["probe.echo"], 0.0)  # Boolean parameter off
    assert res.metadata["fmus"]["probe"]["parameters"]["label"] == "other"


def test_integer_connection_between_two_instances_of_one_fmu(scenario):
    text = PROBE.format(timing="", more="") + """
[[fmu]]
name = "probe2"
path = "CosimFxProbe.fmu"
[fmu.parameters]
offset = 10
[[connection]]
from = "probe.n_out"
to = "probe2.n_in"
[[connection]]
from = "probe.echo"
to = "probe2.x"
"""
    # [[fmu]] after [reference] is still an array entry of the top level
    res = run(scenario(text))
    np.testing.assert_array_equal(res.signals["probe2.n_out"], 17.0)
    np.testing.assert_array_equal(res.signals["probe2.echo"], res.signals["r"])


def test_shared_source_falls_back_to_a_gather(scenario):
    """Two inputs of one FMU driven by one output cannot be read in place: staged."""
    text = """
duration = 0.003
[[fmu]]
name = "probe"
path = "CosimFxProbe.fmu"
[[fmu]]
name = "controller"
path = "CosimFxPControl.fmu"
[fmu.parameters]
kff = 2.0
kpre = 0.5
[[connection]]
from = "probe.echo"
to = "controller.y"
[[connection]]
from = "probe.echo"
to = "controller.r"
[reference]
kind = "sine"
amplitude = 1.0
frequency = 100.0
to = "probe.x"
"""
    sc = scenario(text)
    master = Master(sc)
    res = master.run()
    assert "mv[" in master.source
    r = res.signals["r"]
    # r_next is unconnected (held at 0): u = kff r + kpre (0 - r) + kp (r - r)
    np.testing.assert_allclose(res.signals["controller.u"], 1.5 * r, atol=1e-12)


def test_mixed_output_timings_take_one_call(scenario):
    text = PROBE.format(timing="", more="")
    master = Master(scenario(text))
    master.run()
    assert [c.function for c in master.calls].count("fmi2GetReal") == 1


def test_reference_as_a_plain_input_signal(scenario):
    """A modelling run: the generator drives the plant's voltage directly."""
    text = """
duration = 0.01
[[fmu]]
name = "plant"
path = "CosimFxPlant.fmu"
[fmu.parameters]
tau = 1e-3
[reference]
name = "u"
kind = "sine"
amplitude = 18.0
frequency = 100.0
to = "plant.u"
"""
    res = run(scenario(text))
    u = res.signals["u"]
    a = math.exp(-H / 1e-3)
    y = np.zeros(res.n)
    for k in range(res.n - 1):
        y[k + 1] = a * y[k] + (1 - a) * u[k]
    np.testing.assert_allclose(res.signals["plant.y"], y, atol=1e-12)
    assert res.names == ["u", "plant.u", "plant.y"]


def test_metrics_follow_design(scenario):
    sc = scenario(loop_text(duration=0.05) + '\n[expect]\nactual = "plant.y"\nrms_um = 100\n')
    res = run(sc)
    m = res.metrics("plant.y")
    k0 = 100  # the first period of 100 Hz
    e = res.signals["r"][k0:] - res.signals["plant.y"][k0:]
    r = res.signals["r"][k0:]
    assert m.skipped == k0 and m.samples == 400
    assert math.isclose(m.rms_um, math.sqrt(np.mean(e ** 2)))
    assert math.isclose(m.max_percent, 100 * np.abs(e).max() / (r.max() - r.min()))
    assert res.metrics() == m, "no arguments: the first [expect]"
    assert res.check() == []
    tight = sc.with_parameters({})
    object.__setattr__(tight.expect[0], "rms_um", 1e-6)
    found = run(tight).check()
    assert len(found) == 1 and found[0].what == "expect.rms_um" and "exceeds 1e-06" in str(found[0])


def test_warning_is_logged_and_the_run_goes_on(scenario, caplog):
    sc = scenario(loop_text(duration=0.01)).with_parameters({"plant.warn_at": 0.00505})
    with caplog.at_level(logging.WARNING):
        res = run(sc)
    assert res.complete and res.n == 100
    assert any("warning injected at t=0.0050" in r.getMessage() for r in caplog.records)


def test_discard_stops_with_the_fmus_message(scenario, tmp_path):
    sc = scenario(loop_text(duration=0.01)).with_parameters({"plant.discard_at": 0.00485})
    with pytest.raises(FMUError) as e:
        run(sc, tmp_path / "out")
    err = e.value
    assert err.status == 2 and err.function == "fmi2DoStep" and err.instance == "plant"
    assert "fmi2Discard at t = 0.0048 s" in str(err) and "discard injected at t=0.0048" in str(err)
    assert not err.result.complete and err.result.n == 48
    stem = "loop_plant.discard_at_0.00485"  # the changed scenario's derived name, file-safe
    assert sc.name == "loop+plant.discard_at=0.00485"
    meta = json.loads((tmp_path / "out" / f"{stem}.incomplete.json").read_text())
    assert meta["complete"] is False and meta["samples"] == 48
    assert meta["stopped"].startswith("FMUError: plant (CosimFxPlant): fmi2DoStep")
    csv = np.loadtxt(tmp_path / "out" / f"{stem}.incomplete.csv", delimiter=",", skiprows=1)
    assert csv.shape[0] == 48
    assert not (tmp_path / "out" / f"{stem}.csv").exists()


def test_fatal_stops_and_the_next_run_still_works(scenario):
    sc = scenario(loop_text(duration=0.01))
    with pytest.raises(FMUError) as e:
        run(sc.with_parameters({"plant.fail_at": 0.00305}))
    assert e.value.status == 4
    assert "RuntimeError('plant failure injected at t=0.0030')" in str(e.value)
    assert e.value.result.n == 30
    a, b = run(sc), run(sc)
    np.testing.assert_array_equal(a.data, b.data)


def signal_after_first_chunk(monkeypatch, signum):
    """Send `signum` to this process once the step loop has done its first chunk."""
    sent = []

    def update(self, k):
        if not sent:
            sent.append(k)
            os.kill(os.getpid(), signum)
    monkeypatch.setattr(Progress, "update", update)
    return sent


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_writes_what_was_recorded(scenario, tmp_path, monkeypatch, signum):
    """Ctrl-C and SIGTERM alike: the run stops between chunks, the samples so far are the
    incomplete set, and the handlers are restored."""
    sc = scenario(loop_text(duration=2.0))
    sent = signal_after_first_chunk(monkeypatch, signum)
    with pytest.raises(KeyboardInterrupt) as e:
        run(sc, tmp_path / "out", progress=False)
    res = e.value.result
    assert sent == [1000] and res.n == 2000 and not res.complete, "stops at the next check"
    assert e.value.exit_code == 128 + signum
    assert res.metadata["stopped"] == signal.Signals(signum).name
    # as a `check --workers` process hands it to the parent
    back = pickle.loads(pickle.dumps(e.value))
    assert (back.signum, back.exit_code, back.args) == (signum, 128 + signum, e.value.args)
    assert str(back).endswith(f"{res.n} of 20000 samples recorded")
    mat = scipy.io.loadmat(tmp_path / "out" / "loop.incomplete.mat")
    assert mat["data"].shape[0] == res.n and not mat["complete"].item()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


def test_result_files(scenario, tmp_path, fmus):
    sc = scenario(loop_text(duration=0.02))
    res = run(sc)
    paths = res.write(tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "loop.csv", "loop.json", "loop.mat"], "no temp or lock files are left"
    with open(paths["csv"]) as f:
        assert f.readline().strip() == "t," + ",".join(res.names)
    table = np.loadtxt(paths["csv"], delimiter=",", skiprows=1)
    np.testing.assert_allclose(table[:, 0], res.t)
    np.testing.assert_allclose(table[:, 1:], res.data, rtol=1e-11, atol=1e-12)
    mat = scipy.io.loadmat(paths["mat"], simplify_cells=True)
    np.testing.assert_allclose(mat["signals"]["plant"]["y"], res.signals["plant.y"])
    np.testing.assert_allclose(mat["signals"]["r"], res.signals["r"])
    assert list(mat["names"]) == res.names
    assert mat["metadata"]["fmus"]["plant"]["guid"] == read_model_info(
        fmus["cosim_fx_plant"]).guid
    meta = json.loads(paths["json"].read_text())
    assert meta["package_version"] == importlib.metadata.version("pmp-cosim")
    assert meta["scenario_text"] == sc.text and meta["complete"] is True
    assert meta["fmus"]["controller"]["parameters"] == {"kp": 0.5, "kff": 1.0, "kpre": 0.3}
    assert meta["fmus"]["controller"]["guid"] == read_model_info(fmus["cosim_fx_pcontrol"]).guid
    # a complete run removes an earlier incomplete one of the same name
    (tmp_path / "out" / "loop.incomplete.csv").write_text("old")
    res.write(tmp_path / "out", formats=("csv",))
    assert not (tmp_path / "out" / "loop.incomplete.csv").exists()


def test_progress_only_on_a_tty_or_when_asked(scenario, capsys):
    sc = scenario(loop_text(duration=1.5))
    run(sc)
    assert capsys.readouterr().err == "", "stderr is not a TTY under pytest"
    run(sc, progress=True)
    err = capsys.readouterr().err
    assert "[cosim] loop [" in err and "100.0%" in err and err.endswith("\n")
    run(sc.with_duration(0.5), progress=None)
    assert capsys.readouterr().err == ""


def test_direct_pointers_in_the_closed_loop(scenario):
    """The two-FMU loop reads and writes the recording in place: no staging, 6 calls."""
    master = Master(scenario(loop_text(duration=0.01)))
    master.run()
    assert "mv[" not in master.source
    assert [c.function for c in master.calls] == ["fmi2SetReal", "fmi2DoStep", "fmi2GetReal"] * 2


@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_result_files_get_the_usual_mode(scenario, tmp_path, mask):
    """Not mkstemp's 0600: what open() would create under the umask."""
    res = run(scenario(loop_text(duration=0.01)))
    old = os.umask(mask)
    try:
        paths = res.write(tmp_path / "out", formats=("csv", "mat"))
    finally:
        os.umask(old)
    for p in paths.values():
        assert p.stat().st_mode & 0o777 == 0o666 & ~mask, p
    assert len(paths) == 3 and res.paths == paths


def test_the_plan_gives_the_calls_of_a_step_without_an_fmu_instance(scenario):
    """Plan(sc).calls: what Master renders, worked out from the model descriptions alone."""
    from cosim import Plan
    sc = scenario(loop_text(duration=0.01))
    calls = Plan(sc).calls
    ctrl, plant = sc.fmu("controller").model.variables, sc.fmu("plant").model.variables
    assert [(c.fmu, c.function) for c in calls] == [
        (0, "fmi2SetReal"), (0, "fmi2DoStep"), (0, "fmi2GetReal"),
        (1, "fmi2SetReal"), (1, "fmi2DoStep"), (1, "fmi2GetReal")]
    assert sorted(calls[0].vrs) == sorted(ctrl[n].vr for n in ("r", "y", "r_next"))
    assert calls[5].vrs == (plant["y"].vr,)
    assert all(c.direct is not None and not c.staged for c in calls if c.function != "fmi2DoStep")
    # the controller reads sample k (offset 0); the plant's y, a state, lands in row k+1
    assert calls[0].direct[0] == 0 and calls[5].direct[0] == 1


def test_a_signal_while_loading_writes_nothing(scenario, tmp_path, monkeypatch):
    """SIGTERM before the first step: the run never started, so no set and no folder."""
    from cosim.fmu import FmuInstance
    real, sent = FmuInstance.setup, []

    def setup(self, *a):
        if not sent:  # once: a second SIGTERM acts at once (the default: the process ends)
            sent.append(self.name)
            os.kill(os.getpid(), signal.SIGTERM)
        return real(self, *a)
    monkeypatch.setattr(FmuInstance, "setup", setup)
    with pytest.raises(KeyboardInterrupt) as e:
        run(scenario(loop_text(duration=0.01)), tmp_path / "out")
    assert e.value.result is None and e.value.exit_code == 143
    assert str(e.value) == "stopped by SIGTERM before the first step: nothing recorded"
    assert not (tmp_path / "out").exists()


def test_stop_time_row_is_one_more_row_at_the_duration(scenario):
    """stop_time_row = true (docs/master.md): N + 1 rows, the last at t = duration: a state
    output after the last step (sample N), a feedthrough output held at its last value (no step
    N is taken), the reference r[N]. Rows 0..N-1 are the default run's, bit for bit."""
    base = run(scenario(PROBE.format(timing="", more="")))
    res = run(scenario("stop_time_row = true\n" + PROBE.format(timing="", more="")))
    s, n = res.signals, base.n
    assert base.n == 20 and res.n == n + 1 and res.t[-1] == pytest.approx(0.002, abs=1e-15)
    for name, column in base.signals.items():
        np.testing.assert_array_equal(s[name][:n], column)
    assert s["probe.prev"][n] == s["r"][n - 1] == 18.0  # state: x of the last step
    assert s["probe.steps"][n] == n  # the local after N steps
    assert s["probe.echo"][n] == s["probe.echo"][n - 1]  # feedthrough: held
    assert s["r"][n] == base.scenario.reference.signal.sample(n + 1, 1e-4, 0.002)[n]
    assert res.complete


PLANT_FIRST = """
stop_time_row = true
duration = 0.003
algorithm = "{algorithm}"
[[fmu]]
name = "plant"
path = "CosimFxPlant.fmu"
[[fmu]]
name = "controller"
path = "CosimFxPControl.fmu"
[fmu.parameters]
kp = 0.5
""" + LOOP_WIRING + """[reference]
kind = "sine"
amplitude = 18.0
frequency = 100.0
to = "controller.r"
"""


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_stop_time_row_of_a_loop_whose_input_reads_a_state_output_ahead(scenario, algorithm):
    """The plant listed first: under Gauss-Seidel the controller reads y of the same step (an
    input one row ahead of its source); its stop-time row holds y[N]."""
    res = run(scenario(PLANT_FIRST.format(algorithm=algorithm)))
    y, yc = res.signals["plant.y"], res.signals["controller.y"]
    n = res.n - 1
    assert n == 30 and np.ptp(y) > 0.1
    if algorithm == "gauss-seidel":
        np.testing.assert_array_equal(yc[:n], y[1:n + 1])
        assert yc[n] == y[n]  # held: no y[N + 1] without a step N
    else:
        np.testing.assert_array_equal(yc, y)


def test_the_plan_fills_a_buffer_in_parts_as_it_fills_it_whole(scenario):
    """Plan.fill_rows over any split of the rows (a long fast run's feed, engine/feed.py) writes
    what Plan.fill writes, reading the reference's samples from the part's own start."""
    from cosim import Plan
    from cosim.plan import Kind
    plan = Plan(scenario(loop_text(duration=0.0123)))
    N = plan.sc.n_steps
    kinds = {n.kind for n in plan.nodes}
    assert {Kind.REF, Kind.AHEAD} <= kinds
    r = plan.reference_samples()
    whole = np.full((N + 3, plan.ncols), -7.0)
    plan.fill(whole, r)
    for cuts in ([0, 1, 2, 57, N, N + 1, N + 2, N + 3], [0, 100, N + 3], [0, N + 3]):
        parts = np.full_like(whole, -7.0)
        for a, b in zip(cuts, cuts[1:]):
            lo = max(a - 1, 0)
            plan.fill_rows(parts, plan.reference_samples(lo, min(b, N + 1)), a, b, lo)
        assert np.array_equal(parts, whole), cuts
    ref = [n.col for n in plan.nodes if n.kind == Kind.REF][0]
    assert whole[0, ref] == r[0] and np.array_equal(whole[1:N + 2, ref], r)
    assert np.all(whole[N + 2, ref] == -7.0)  # row N + 2 is the master's, not the reference's
