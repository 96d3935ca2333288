"""Guards a user needs (issue 8.3): too small an excitation, fits on a search bound, the output
path before the fit, `pmp run` files read as they are, --column per file, progress."""
import numpy as np
import pytest

from fmus.pmp_model.bouc_wen import BW_DEFAULTS, BoucWen
from fmus.pmp_model.linear import LinearBlock
from fmus.pmp_model.recording import Recording, write_csv
from identification import cli
from identification.data import load_recording
from identification.fit import BW_BOUNDS, RBWIdentification, fit_bouc_wen, identify
from identification.guards import bound_warnings
from identification.refine import refine_output_error
from pmp.cli import main as pmp_main

from .excitations import ident_sine, ident_sweep, ident_wide, sine

FAST = dict(popsize=8, maxiter=30)


def platform(u):
    return LinearBlock.second_order(1500.0, 0.7).simulate(BoucWen().simulate(u))


def test_too_small_an_excitation_is_an_error_that_says_why():
    t, u = sine(1.0, 3.0, amplitude=0.0005, offset=5.0)  # 1 mV around 5 V
    _, uw = ident_sweep()
    with pytest.raises(ValueError, match=r"tiny: the sine recording's input u spans only 0.001 V "
                                         r"\(4.9995..5.0005 V\): too small an excitation"):
        identify(Recording(t, u, platform(u), source="tiny"), (uw, platform(uw)), **FAST)


def test_a_fit_on_a_search_bound_names_the_parameter():
    _, u = ident_sine(1.0)
    y = BoucWen().simulate(u)
    narrow = ((0.5, 1.0),) + BW_BOUNDS[1:]  # the true d = 1.0988 lies above it
    res = fit_bouc_wen(u, y, bounds=narrow, popsize=8, maxiter=40, rng=0)
    notes = bound_warnings("Bouc-Wen fit (CMTPDE)", res.x, narrow)
    assert len(notes) == 1 and notes[0].startswith("Bouc-Wen fit (CMTPDE): d = 0.99")
    assert "ended on its upper search bound 1: the bound, not the data, set it" in notes[0]
    assert bound_warnings("x", np.array(list(BW_DEFAULTS.values())), BW_BOUNDS) == []
    # the output-error refinement reports its own
    _, uw = ident_sweep(1.0)
    x0 = list(BW_DEFAULTS.values()) + [1500.0, 0.7]
    _, info = refine_output_error([(u, platform(u)), (uw, platform(uw))], x0, narrow)
    assert info["at_bound"] == ["d"] and info["cost_after_um"] <= info["cost_before_um"]


def test_a_wide_chirp_is_structure_selection_s_and_is_told_apart_from_the_sweep(capsys, tmp_path):
    (ts, us), (tw, uw), (tc, uc) = ident_sine(), ident_sweep(), ident_wide()
    sine_, sweep_, wide = (Recording(t, u, platform(u), source=name) for t, u, name in
                           ((ts, us, "s"), (tw, uw, "w"), (tc, uc, "c")))
    with pytest.raises(ValueError, match=r"^a wide chirp is fitted by structure selection only "
                                         r"\(structure 'auto'\); the paper's class"):
        identify(sine_, sweep_, wide, structure="rbw", **FAST)
    with pytest.raises(ValueError, match=r"^c: given as the sweep recording but its input looks "
                                         r"like a sine"):
        identify(sine_, Recording(ts, us, platform(us), source="c"), wide, structure="auto",
                 **FAST)
    with pytest.raises(ValueError, match=r"^w: given as the wide recording but its input looks "
                                         r"like a sweep"):
        identify(sine_, sweep_, sweep_, structure="auto", **FAST)
    paths = []
    for rec in (wide, sine_, wide):
        paths.append(tmp_path / f"{len(paths)}.csv")
        write_csv(paths[-1], rec.t, rec.u, rec.y)
    assert cli.main(["identify", *map(str, paths), "-o", str(tmp_path / "p.toml")]) == 2
    assert ("identify needs one 1 Hz sine and one swept-sine recording (and for a stage of your "
            "own, one wide chirp to kHz); got ") in capsys.readouterr().err


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("guards")
    (ts, us), (tw, uw) = ident_sine(), ident_sweep()
    np.savetxt(d / "sine.csv", np.column_stack([ts, us, platform(us)]), delimiter=",",
               header="time,volt,disp", comments="")
    write_csv(d / "sweep.csv", tw, uw, platform(uw))
    return d


def test_output_path_is_checked_before_the_fit(files, monkeypatch, capsys):
    monkeypatch.setattr(RBWIdentification, "fit",
                        lambda *a, **k: pytest.fail("fitted before the output was checked"))
    (files / "a_file").write_text("")
    args = ["identify", str(files / "sine.csv"), str(files / "sweep.csv"),
            "--column", "sine.csv:t=time", "--column", "sine.csv:u=volt",
            "--column", "sine.csv:y=disp"]
    assert cli.main(args + ["-o", str(files / "a_file" / "p.toml")]) == 2
    assert "a_file is a file" in capsys.readouterr().err
    assert cli.main(args + ["--out", str(files)]) == 2
    assert "is a folder; an output file is expected" in capsys.readouterr().err


def test_ctrl_c_writes_nothing_and_says_so(files, monkeypatch, capsys):
    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(RBWIdentification, "fit", interrupted)
    out = files / "interrupted.toml"
    assert cli.main(["identify", str(files / "sine.csv"), str(files / "sweep.csv"), "-o",
                     str(out), "--column", "sine.csv:t=time", "--column", "sine.csv:u=volt",
                     "--column", "sine.csv:y=disp", "-q"]) == 130
    assert capsys.readouterr().err.strip() == "interrupted" and not out.exists()


def test_column_per_file_and_progress(files, capsys):
    out = files / "p.toml"
    argv = ["identify", str(files / "sine.csv"), str(files / "sweep.csv"), "-o", str(out),
            "--column", "sine.csv:t=time", "--column", "sine.csv:u=volt",
            "--column", "sine.csv:y=disp", "--popsize", "8", "--maxiter", "30", "--structure", "rbw"]
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "identify: Bouc-Wen fit, round 1/1 (CMTPDE, 30000 samples)" in err
    assert "identify: output-error refinement" in err and out.exists()
    # the same mapping for every file fails on the sweep, which has t, u, y
    bad = [a.replace("sine.csv:", "") for a in argv]
    assert cli.main(bad + ["-q"]) == 2
    captured = capsys.readouterr().err
    assert "sweep.csv: missing column 'time'" in captured and "Bouc-Wen fit" not in captured
    assert cli.main(argv + ["--column", "other.csv:y=x"]) == 2
    assert "'other.csv' is none of the files given" in capsys.readouterr().err


def test_a_run_file_is_read_as_it_is(fmu_dir, tmp_path, capsys):
    """`pmp run` writes <name>.mat (signals.plant.u, signals.plant.y) and <name>.csv (plant.u,
    plant.y columns): both load as the identification's recordings, equal to each other."""
    sc = tmp_path / "rec.toml"
    sc.write_text(f'''name = "rec"
duration = 0.2
record = ["plant.u", "plant.y"]
[[fmu]]
name = "plant"
path = "{fmu_dir / 'PmpPlant.fmu'}"
[reference]
kind = "sine"
amplitude = 18.0
frequency = 10.0
to = "plant.u"
''')
    assert pmp_main(["run", str(sc), "-o", str(tmp_path / "runs"), "-q"]) == 0
    capsys.readouterr()
    mat = load_recording(tmp_path / "runs" / "rec.mat")
    csv = load_recording(tmp_path / "runs" / "rec.csv")
    assert len(mat) == 2000 and np.ptp(mat.u) > 35.0
    assert np.array_equal(mat.u, csv.u) and np.array_equal(mat.y, csv.y)
    _, y_ref = RBWIdentification.from_dict({
        "bouc_wen": dict(BW_DEFAULTS), "inverse_bouc_wen": dict(BW_DEFAULTS),
        "linear": {"b": LinearBlock.second_order().b, "a": LinearBlock.second_order().a,
                   "dt": 1e-4},
        "prandtl_ishlinskii": {"thresholds": [0.0], "weights": [1.0]}}).predict(mat.u)
    assert np.max(np.abs(mat.y - y_ref)) < 1e-9  # u and y of the same FMU, aligned


def test_y_in_metres_is_warned_of_before_the_fit():
    """y in metres goes through identification to parameters that mean nothing: said before the
    fit, and in its warnings (issue 20.9)."""
    from identification.guards import unit_warnings
    t, u = ident_sine()
    y = platform(u)
    assert unit_warnings(Recording(t, u, y, source="um.csv"), "sine") == []
    for scale, unit in ((1e-6, "metres"), (1e-3, "millimetres"), (1e3, "nanometres")):
        notes = unit_warnings(Recording(t, u, y * scale, source="m.csv"), "sine")
        assert len(notes) == 1 and notes[0].startswith("m.csv: the sine recording's y spans ")
        assert f"is y in {unit}?" in notes[0] and "will not describe the stage" in notes[0]
    said = []
    _, uw = ident_sweep()
    with pytest.raises(ValueError):  # this short a search fails on it, after the warnings
        identify(Recording(t, u, y * 1e-6, source="m.csv"), (uw, platform(uw) * 1e-6),
                 progress=said.append, refine=False, alternations=1, **FAST)
    assert said[0].startswith("warning: m.csv: the sine recording's y spans ")
    assert said[1].startswith("warning: <sweep>: the sweep recording's y spans ") or \
        "the sweep recording's y spans" in said[1]
    assert all("is y in metres?" in w for w in said[:2])
