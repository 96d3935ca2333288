"""Whole-pipeline identification (issue 4): accuracy on the default platform, files, CLI.

The default platform: BoucWen() (the paper's values) then LinearBlock.second_order(1500, 0.7)
at 1e-4 s. Reduced CMTPDE settings (D = 12, Gmax = 100) keep the file fast; the accuracy targets
hold with them (the defaults are D = 20, Gmax = 200).
"""
import json
import re
import subprocess
import sys
import tomllib

import numpy as np
import pytest

from fmus.pmp_model.bouc_wen import BW_DEFAULTS, IBW_DEFAULTS, BoucWen, InverseBoucWen
from fmus.pmp_model.linear import LinearBlock
from fmus.pmp_model.recording import Recording, write_csv
from identification import cli
from identification.fit import (RBWIdentification, fit_bouc_wen, fit_inverse_bouc_wen,
                                fit_prandtl_ishlinskii, fit_quality, identify, load_parameters,
                                max_error_percent)
from identification.rls import frequency_response_error

from .excitations import ident_sine, ident_sweep, sine

P_BW = np.array(list(BW_DEFAULTS.values()))
F_BAND = np.linspace(1.0, 100.0, 199)
FAST = dict(popsize=12, maxiter=100)


def plant(u, noise=0.0, seed=0):
    """The default platform: y = G{BW(u)} + Gaussian sensor noise [um]."""
    y = LinearBlock.second_order(1500.0, 0.7).simulate(BoucWen().simulate(u))
    return y + noise * np.random.default_rng(seed).standard_normal(len(u))


def recording(t, u, noise=0.0, seed=0, name="rec"):
    return Recording(t, u, plant(u, noise, seed), source=name)


def rel_errors(model):
    return np.abs(np.array([model.bw_[k] for k in BW_DEFAULTS]) / P_BW - 1.0)


@pytest.fixture(scope="module")
def noiseless():
    sine_rec = recording(*ident_sine(3.0), name="sine")
    sweep_rec = recording(*ident_sweep(), name="sweep")
    return identify(sine_rec, sweep_rec, rng=0, **FAST), sine_rec, sweep_rec


def test_noiseless_bouc_wen_exact(noiseless):
    model = noiseless[0]
    err = rel_errors(model)
    assert np.all(err < 1e-8), f"BW relative errors {err}"  # after the output-error refinement
    # why the alternation: the first round fits d*u + H to y directly (the paper's eq. 5) and
    # the linear block's lag of about two samples then skews gamma by far more than 0.5 %
    first = model.rounds_[0]["bouc_wen"]
    assert abs(first["gamma"] / BW_DEFAULTS["gamma"] - 1.0) > 0.1


def test_noiseless_linear_block_frequency_response(noiseless):
    model = noiseless[0]
    mag, ph = frequency_response_error(model.linear_, LinearBlock.second_order(1500.0, 0.7),
                                       F_BAND)
    assert mag < 1e-6 and ph < 1e-6, (mag, ph)
    assert model.fn_ == pytest.approx(1500.0, rel=1e-8)
    assert model.zeta_ == pytest.approx(0.7, rel=1e-8)
    assert model.linear_.dc_gain == pytest.approx(1.0, abs=1e-12)


def test_noiseless_inverse_and_pi(noiseless):
    model, sine_rec, _ = noiseless
    q = model.quality_
    # cascade BW(IBW(r)) on the measured 1 Hz output: the fitted inverse beats the paper's values
    r = sine_rec.y
    paper = fit_quality(BoucWen().simulate(InverseBoucWen(**IBW_DEFAULTS).simulate(r)), r, 10000)
    assert q["inverse_bouc_wen"]["rms_um"] < 0.03 < paper["rms_um"]
    assert q["inverse_bouc_wen"]["rms_v"] < 0.02
    assert q["prandtl_ishlinskii"]["rms_um"] < 0.03
    assert q["prandtl_ishlinskii"]["max_percent"] < 0.3
    assert all(w >= 0 for w in model.pi_weights_)
    assert model.fit_["cost_after_um"] < 1e-9  # RBW model vs y over both records, RMS [um]
    assert q["linear"]["rms_um"] < 1e-9


def test_noisy_10nm_within_1_percent_and_0p01_db():
    # 10 s of the 1 Hz sine: with 3 s the noise scatter of gamma alone is about 1.4 % (one
    # standard deviation, docs/identification.md); here it lands 0.8 % off (seeded noise)
    sine_rec = recording(*ident_sine(10.0), noise=0.01, seed=1, name="sine")
    sweep_rec = recording(*ident_sweep(), noise=0.01, seed=2, name="sweep")
    model = identify(sine_rec, sweep_rec, rng=0, **FAST)
    err = rel_errors(model)
    assert np.all(err < 0.01), f"BW relative errors {err}"
    mag, ph = frequency_response_error(model.linear_, LinearBlock.second_order(1500.0, 0.7),
                                       F_BAND)
    assert mag < 0.01, (mag, ph)
    assert ph < 0.01
    assert model.quality_["linear"]["rms_um"] == pytest.approx(0.01, rel=0.05)  # the noise


def test_parameter_file_round_trip(noiseless, tmp_path):
    model = noiseless[0]
    path = model.write(tmp_path / "params.toml")
    with open(path, "rb") as fh:
        d = tomllib.load(fh)
    for table, keys in (("bouc_wen", ("d", "alpha", "beta", "gamma")),
                        ("linear", ("fn", "zeta", "b", "a", "dt")),
                        ("inverse_bouc_wen", ("d", "alpha", "beta", "gamma")),
                        ("prandtl_ishlinskii", ("thresholds", "weights"))):
        assert set(d[table]) == set(keys), table
    # the fit figures sit in [fit] of their own, none in a parameter table
    for block in ("bouc_wen", "linear", "inverse_bouc_wen", "prandtl_ishlinskii"):
        assert d["fit"][f"{block}_rms_um"] == model.quality_[block]["rms_um"]
        assert d["fit"][f"{block}_max_percent"] == model.quality_[block]["max_percent"]
    back = load_parameters(path)
    assert back.bw_ == model.bw_ and back.ibw_ == model.ibw_  # floats round-trip exactly
    assert np.array_equal(back.linear_.b, model.linear_.b)
    assert np.array_equal(back.linear_.a, model.linear_.a)
    assert back.linear_.dt == 1e-4 and back.fn_ == model.fn_
    assert back.pi_weights_ == model.pi_weights_
    assert back.quality_["bouc_wen"]["rms_um"] == model.quality_["bouc_wen"]["rms_um"]
    _, u = sine(10.0, 0.3)
    assert np.array_equal(back.predict(u)[1], model.predict(u)[1])
    # broken files are reported with the file and the table
    bad = tmp_path / "bad.toml"
    bad.write_text(path.read_text().replace("[inverse_bouc_wen]", "[other]"))
    with pytest.raises(ValueError, match=r"bad.toml: missing table \[inverse_bouc_wen\]"):
        load_parameters(bad)
    bad.write_text(path.read_text().replace("beta = ", "beta = -", 1))
    with pytest.raises(ValueError, match=r"bad.toml: parameter bouc_wen.beta = -"):
        load_parameters(bad)
    with pytest.raises(ValueError, match=r"nofile.toml: no such file"):
        load_parameters(tmp_path / "nofile.toml")
    # the older layout, fit figures inside the block tables, still loads with them
    older = {k: dict(v) for k, v in d.items() if k != "fit"}
    for block, q in model.quality_.items():
        older[block].update(q)
    again = RBWIdentification.from_dict(older, "older")
    assert again.quality_ == model.quality_ and again.bw_ == model.bw_
    bad.write_text("[bouc_wen\n")
    with pytest.raises(ValueError, match="not a valid TOML"):
        load_parameters(bad)


def test_validation_table_and_figure(noiseless, tmp_path):
    model = noiseless[0]
    recs = [recording(*sine(f, 0.5 if f > 1 else 2.0), name=f"sine{f}") for f in (1, 10, 100)]
    rows = model.validate(recs)
    assert [(round(r["frequency_hz"]), r["method"]) for r in rows] == [
        (1, "bw"), (1, "rbw"), (10, "bw"), (10, "rbw"), (100, "bw"), (100, "rbw")]
    by = {(round(r["frequency_hz"]), r["method"]): r for r in rows}
    # the virtual platform is exactly RBW: RBW errors vanish, BW errors grow with frequency
    assert by[(100, "rbw")]["rms_um"] < 1e-9 < 1e-3 < by[(1, "bw")]["rms_um"]
    assert by[(100, "bw")]["rms_um"] > 1.0 and by[(100, "bw")]["max_percent"] > 4.0
    assert by[(1, "bw")]["rms_um"] < by[(10, "bw")]["rms_um"] < by[(100, "bw")]["rms_um"]
    png = model.plot_validation(recs, tmp_path / "loops.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_metrics():
    e = np.array([0.0, -2.0, 1.0, 1.0])
    assert max_error_percent(e, np.array([0.0, 10.0])) == 20.0
    q = fit_quality(np.array([5.0, 1.0, 2.0, 2.0]), np.array([0.0, 0.0, 1.0, 3.0]), skip=2)
    assert q == {"rms_um": 1.0, "max_percent": 50.0}


@pytest.fixture(scope="module")
def csv_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    files = {}
    for name, (t, u) in (("sine", ident_sine(3.0)), ("sweep", ident_sweep()),
                         ("val50", sine(50.0, 0.5))):
        files[name] = d / f"{name}.csv"
        write_csv(files[name], t, u, plant(u, 0.01, len(files)))
    return d, files


def test_cli_in_process_json_and_table(csv_files, capsys):
    d, f = csv_files
    out = d / "new" / "p.toml"  # a folder check_output_file accepts and the writers make
    argv = ["identify", str(f["sweep"]), str(f["sine"]), "-o", str(out), "--validate",
            str(f["val50"]), "--json", "--popsize", "8", "--maxiter", "30", "--structure", "rbw"]
    assert cli.main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["output"] == str(out) and out.exists()
    assert set(res["parameters"]) >= {"bouc_wen", "linear", "inverse_bouc_wen",
                                      "prandtl_ishlinskii"}
    assert [r["method"] for r in res["validation"]] == ["bw", "rbw"]
    assert (d / "new" / "p-validation.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert load_parameters(out).bw_ == {k: res["parameters"]["bouc_wen"][k] for k in BW_DEFAULTS}
    # a bad file: exit code 2 and a message naming the file
    bad = d / "bad.csv"
    bad.write_text("t,u\n0,1\n")
    assert cli.main(["identify", str(bad), str(f["sweep"]), "-o", str(d / "x.toml")]) == 2
    assert "bad.csv: missing column 'y'" in capsys.readouterr().err
    # two sines: not a sine plus a sweep
    assert cli.main(["identify", str(f["sine"]), str(f["val50"]), "-o", str(d / "x.toml")]) == 2
    assert "one 1 Hz sine and one swept-sine" in capsys.readouterr().err


def test_cli_registers_on_another_parser():
    import argparse
    parser = argparse.ArgumentParser(prog="pmp")
    sub = parser.add_subparsers(dest="command")
    cli.add_identify_parser(sub)
    args = parser.parse_args(["identify", "a.csv", "b.mat", "--validate", "c.csv", "d.csv"])
    assert args.func is cli.run_identify and args.output == "params.toml"
    assert args.data == ["a.csv", "b.mat"] and args.validate == ["c.csv", "d.csv"]
    assert not args.json


def test_cli_standalone_module(csv_files):
    d, f = csv_files
    out = d / "standalone.toml"
    proc = subprocess.run([sys.executable, "-m", "identification.cli", "identify", str(f["sine"]),
                           str(f["sweep"]), "-o", str(out), "--popsize", "8", "--maxiter", "30", "--structure", "rbw"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "bouc_wen" in proc.stdout and "RMS [um]" in proc.stdout and out.exists()


# ---- the parameter file as the FMUs' parameters ---------------------------------------------
def _wrapper_parameters(script):
    """Parameter names of an FMU wrapper's SPECS, imported as fmus/build.py does."""
    pytest.importorskip("pythonfmu")
    from fmus.build import WRAPPERS, _wrapper_module
    module = _wrapper_module(WRAPPERS / script)
    return [s.name for s in module.SPECS if s.causality == "parameter"]


def test_parameter_file_has_fmu_ready_plant_and_controller_tables(noiseless, tmp_path):
    model = noiseless[0]
    path = model.write(tmp_path / "params.toml")
    with open(path, "rb") as fh:
        d = tomllib.load(fh)
    # the tables of before are unchanged
    assert set(d) == {"identification", "bouc_wen", "linear", "inverse_bouc_wen",
                      "prandtl_ishlinskii", "fit", "plant", "controller"}
    assert {k: d["bouc_wen"][k] for k in BW_DEFAULTS} == model.bw_
    plant = d["plant"]
    assert list(plant) == ["d", "alpha", "beta", "gamma", "fn", "zeta"]
    assert plant == {**model.bw_, "fn": model.fn_, "zeta": model.zeta_}
    ctrl = d["controller"]
    assert list(ctrl)[:6] == ["d", "alpha", "beta", "gamma", "fn", "zeta"]
    assert {k: ctrl[k] for k in BW_DEFAULTS} == model.ibw_
    assert ctrl["fn"] == model.fn_ and ctrl["zeta"] == model.zeta_
    assert [ctrl[f"pi_r[{i}]"] for i in range(1, 11)] == model.pi_thresholds_
    assert [ctrl[f"pi_w[{i}]"] for i in range(1, 11)] == model.pi_weights_
    assert len(ctrl) == 26
    # exactly the FMUs' parameter names (pi_r[i] as quoted TOML keys)
    plant_names = _wrapper_parameters("pmp_plant_fmu.py")
    ctrl_names = _wrapper_parameters("pmp_controller_fmu.py")
    assert set(plant) <= set(plant_names) and set(ctrl) <= set(ctrl_names)
    assert {n for n in ctrl_names if n.startswith("pi_")} == {k for k in ctrl if k.startswith("pi_")}
    assert '"pi_r[10]" = ' in path.read_text()
    # reading: the copies must agree with the identification tables; older files lack them
    back = load_parameters(path)
    assert back.bw_ == model.bw_ and back.to_dict()["controller"] == ctrl
    text = path.read_text()
    bad = tmp_path / "edited.toml"
    bad.write_text(text.replace(f"[plant]\nd = {plant['d']!r}", "[plant]\nd = 1.5"))
    with pytest.raises(ValueError, match=r"edited.toml: \[plant\] d = 1.5 differs from the "
                                         r"identified value"):
        load_parameters(bad)
    old = tmp_path / "old.toml"
    old.write_text(text[:text.index("\n[plant]\n")])
    assert load_parameters(old).ibw_ == model.ibw_
    # PmpController has exactly 10 PI operators: another count cannot be written
    other = load_parameters(path)
    other.pi_thresholds_, other.pi_weights_ = other.pi_thresholds_[:7], other.pi_weights_[:7]
    with pytest.raises(ValueError, match=r"exactly 10 PI operators .*7 thresholds and 7 weights"):
        other.write(tmp_path / "seven.toml")


# ---- errors --------------------------------------------------------------------------------
def test_failed_cmtpde_fit_says_which_fit(csv_files, capsys):
    u = ident_sine(1.0)[1]
    y = plant(u)
    unbounded = ((0.5, 2.0), (-2.0, 1.0), (0.0, 0.5), (1.0, 2.0))  # beta < |gamma| everywhere
    with pytest.raises(ValueError, match=r"^Bouc-Wen fit: no bounded parameter set found "
                                         r"\(beta > \|gamma\|\) in 3 generations of 4; raise "
                                         r"--popsize/--maxiter"):
        fit_bouc_wen(u, y, bounds=unbounded, popsize=4, maxiter=3)
    with pytest.raises(ValueError, match=r"^inverse Bouc-Wen fit: no bounded parameter set found "
                                         r"\(beta > \|gamma\|\) in 2 generations of 5"):
        fit_inverse_bouc_wen(u, y, bounds=unbounded, popsize=5, maxiter=2)
    # the command: too small a search ends with which fit failed, and writes nothing
    d, f = csv_files
    out = d / "tiny.toml"
    # (the paper's class: the RLS of a BW fit that far off is unstable; structure selection's
    # output-error fits start from it and repair it, tests/identification/test_structure.py)
    assert cli.main(["identify", str(f["sine"]), str(f["sweep"]), "-o", str(out),
                     "--popsize", "4", "--maxiter", "2", "--structure", "rbw"]) == 2
    err = capsys.readouterr().err
    assert re.search(r"(Bouc-Wen|linear block) fit.*raise --popsize/--maxiter", err), err
    assert "parameter beta" not in err
    assert not out.exists()


def test_cli_loads_validation_files_before_fitting(csv_files, capsys, monkeypatch):
    d, f = csv_files
    out = d / "never.toml"
    from identification import fit as fit_module
    monkeypatch.setattr(fit_module.RBWIdentification, "fit",
                        lambda *a, **k: pytest.fail("fitted before the validation files loaded"))
    assert cli.main(["identify", str(f["sine"]), str(f["sweep"]), "-o", str(out),
                     "--validate", str(f["val50"]), str(d / "missing.csv")]) == 2
    assert "missing.csv: no such file" in capsys.readouterr().err
    assert not out.exists()


def test_cli_scenarios_use_the_default_build_dir(tmp_path, monkeypatch, capsys):
    """--build-dir, else $PMP_BUILD_DIR, else the FMU cache folder (fmus.build.default_build_dir,
    through cosim.cli.default_build_dir)."""
    from pathlib import Path

    from fmus.build import default_build_dir
    from identification import record
    seen = []

    def fake(path, build_dir=None, signals=None):
        seen.append(build_dir)
        raise ValueError("stop here")

    monkeypatch.setattr(record, "record_scenario", fake)
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("PMP_BUILD_DIR", raising=False)
    cache = default_build_dir()
    argv = ["identify", "a.toml", "b.toml", "-o", str(tmp_path / "p.toml")]
    assert cli.main(argv) == 2
    monkeypatch.setenv("PMP_BUILD_DIR", str(tmp_path / "env"))
    assert cli.main(argv) == 2
    assert cli.main(argv + ["--build-dir", "given"]) == 2
    assert seen == [cache, tmp_path / "env", Path("given")]
    assert "stop here" in capsys.readouterr().err


def test_pi_fit_recovers_the_weights_of_a_pi_platform():
    """NNLS on the play operators gives back the weights of data a PI model made, first period
    left out, and non-negative floats."""
    from fmus.pmp_model.prandtl_ishlinskii import PrandtlIshlinskii, PI_DEFAULT_THRESHOLDS
    _, u = ident_sine(2.0)
    truth = [0.4, 0.3, 0.0, 0.1, 0.05, 0.0, 0.02, 0.0, 0.01, 0.0]
    y = PrandtlIshlinskii(PI_DEFAULT_THRESHOLDS, truth).simulate(u)
    r, w = fit_prandtl_ishlinskii(u, y, PI_DEFAULT_THRESHOLDS, 10000)
    assert r == list(PI_DEFAULT_THRESHOLDS)
    assert np.max(np.abs(np.array(w) - truth)) < 1e-9
    assert all(isinstance(x, float) and x >= 0.0 for x in r + w)


# ---- output-error refinement (issue 8.1) -----------------------------------------------------
def test_output_error_refinement_on_another_linear_block(tmp_path):
    """Data of the model class (the core's platform with fn = 750 Hz, zeta = 0.45, 5 nm noise):
    the joint output-error fit lands on the truth, and the parameter file says how it went."""
    def rig(u, seed):
        y = LinearBlock.second_order(750.0, 0.45).simulate(BoucWen().simulate(u))
        return y + 0.005 * np.random.default_rng(seed).standard_normal(len(u))

    (ts, us), (tw, uw) = ident_sine(), ident_sweep()
    model = identify((ts, us, rig(us, 1)), (tw, uw, rig(uw, 2)), rng=0, **FAST)
    assert model.fn_ == pytest.approx(750.0, rel=2e-3)
    assert model.zeta_ == pytest.approx(0.45, rel=2e-3)
    assert np.all(rel_errors(model) < 0.005)
    fit = model.fit_
    assert fit["cost_after_um"] <= fit["cost_before_um"] and fit["cost_after_um"] < 0.0052
    assert fit["iterations"] >= 1 and fit["method"].startswith("output error")
    for f in (10, 50, 100):  # G(j 2 pi f) of the continuous second-order G
        r = f / 750.0
        h = 1.0 / (1.0 - r * r + 2j * 0.45 * r)
        assert fit[f"phase_deg_{f}hz"] == pytest.approx(np.degrees(np.angle(h)), abs=0.05)
        assert fit[f"gain_db_{f}hz"] == pytest.approx(20 * np.log10(abs(h)), abs=1e-3)
    # the [plant] table is G as the FMU builds it: the refined fn, zeta, and [linear] agrees
    d = tomllib.loads(model.write(tmp_path / "p.toml").read_text())
    assert d["plant"]["fn"] == model.fn_ and d["linear"]["fn"] == model.fn_
    assert {"method", "cost_before_um", "cost_after_um", "iterations",
            "gain_db_100hz", "phase_deg_100hz"} <= set(d["fit"])
    assert np.allclose(d["linear"]["a"], LinearBlock.second_order(model.fn_, model.zeta_).a,
                       rtol=0, atol=1e-15)
