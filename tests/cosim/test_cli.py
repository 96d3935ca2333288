"""`python -m cosim.cli run|check` and the functions pmp/cli.py calls."""
import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.cosim.fixtures.cosim_fixtures import loop_text

from cosim import Result, ScenarioError
from cosim.cli import (add_check_parser, add_run_parser, check, main, parse_overrides,
                       run_scenario_cli)



@pytest.fixture
def scenarios(tmp_path, fmus):
    """A folder with a passing scenario, a failing one, one without [expect] and a parameter
    file (TOML, not a scenario)."""
    d = tmp_path / "scenarios"
    d.mkdir()
    for f in fmus.values():
        (d / f.name).symlink_to(f)
    (d / "good.toml").write_text(loop_text(duration=0.03) +
                                 '\n[expect]\nactual = "plant.y"\nrms_um = 50\nmax_percent = 90\n')
    (d / "tight.toml").write_text(loop_text(duration=0.03) +
                                  '\n[expect]\nactual = "plant.y"\nrms_um = 0.001\n')
    (d / "plain.toml").write_text(loop_text(duration=0.01))
    (d / "params").mkdir()
    (d / "params" / "ident.toml").write_text("[first_order]\ntau = 1e-3\n")
    return d


def test_parse_overrides():
    assert parse_overrides(["controller.mode=3", "plant.tau=2e-3", "x.on=true", "x.s=abc"]) == {
        "controller.mode": 3, "plant.tau": 2e-3, "x.on": True, "x.s": "abc"}
    with pytest.raises(ScenarioError, match="expected KEY=VALUE"):
        parse_overrides(["controller.mode"])


def test_run_scenario_cli(scenarios, tmp_path):
    res = run_scenario_cli(scenarios / "good.toml", tmp_path / "out", duration=0.02,
                           overrides=["controller.kp=0.8", "reference.frequency=50.0"])
    assert res.n == 200 and res.scenario.fmu("controller").parameters["kp"] == 0.8
    assert res.scenario.reference.signal.frequency == 50.0
    # a changed scenario has a derived name: the base scenario's files stay as they are
    stem = "loop_reference.frequency_50.0_controller.kp_0.8"
    assert res.scenario.name == "loop+reference.frequency=50.0+controller.kp=0.8"
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        f"{stem}.csv", f"{stem}.json", f"{stem}.mat"]
    # the set loaded back is the scenario as run (not the file's 0.03 s, kp 0.5, 100 Hz): its
    # metrics skip the first period of 50 Hz, as the run's
    loaded = Result.load(tmp_path / "out" / f"{stem}.json")
    assert loaded.scenario.name == res.scenario.name and loaded.scenario.duration == 0.02
    assert loaded.scenario.fmu("controller").parameters["kp"] == 0.8
    assert loaded.scenario.reference.signal.frequency == 50.0
    assert loaded.scenario.skip_seconds() == 0.02
    assert loaded.metrics("plant.y", skip=0.005) == res.metrics("plant.y", skip=0.005)


def test_main_run(scenarios, tmp_path, capsys):
    code = main(["run", str(scenarios / "good.toml"), "--out", str(tmp_path / "o"), "-q",
                 "--set", "controller.kp=0.7", "--format", "csv"])
    out = capsys.readouterr().out
    assert code == 0
    assert "loop+controller.kp=0.7: 300 samples" in out and "e = r - plant.y: MAX" in out
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == [
        "loop_controller.kp_0.7.csv", "loop_controller.kp_0.7.json"]


def test_main_run_errors(scenarios, capsys):
    assert main(["run", str(scenarios / "good.toml"), "--no-write", "--set",
                 "controller.mdoe=3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("python -m cosim.cli run: error: ") and "override controller.mdoe: unknown variable 'mdoe'" in err
    assert main(["run", str(scenarios / "good.toml"), "--no-write", "--set",
                 "plant.fail_at=0.0105"]) == 1
    assert "fmi2Fatal at t = 0.0105 s" in capsys.readouterr().err
    # finite parameters whose reference overflows: one line naming the file, exit 2
    assert main(["run", str(scenarios / "good.toml"), "--no-write", "-q", "--set",
                 "reference.amplitude=1e308", "--set", "reference.offset=1e308"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "good.toml: reference: not finite at t = " in err


def test_check_lists_each_shortfall(scenarios, capsys):
    found = check(scenarios)
    out = capsys.readouterr().out
    assert len(found) == 1
    assert found[0].scenario.endswith("tight.toml") and found[0].what == "expect.rms_um"
    assert "ok    " in out and "FAIL  " in out and "skip  " in out
    assert "shortfall: " in out and "2 scenario(s) checked, 1 shortfall(s)" in out
    assert f"skip  {scenarios / 'params' / 'ident.toml'} (not a scenario)" in out, \
        "parameter files are not scenarios: listed as skipped, not run"
    assert main(["check", str(scenarios)]) == 1
    capsys.readouterr()
    assert main(["check", str(scenarios / "good.toml")]) == 0


def test_check_json(scenarios, capsys):
    found = check(scenarios, json=True)
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is False and len(report["shortfalls"]) == len(found) == 1
    by = {Path(s["scenario"]).name: s for s in report["scenarios"]}
    assert by["good.toml"]["ok"] and by["good.toml"]["metrics"][0]["rms_um"] < 50
    assert by["plain.toml"]["skipped"] == "no [expect]"


def test_check_reports_broken_scenarios(scenarios, capsys):
    (scenarios / "broken.toml").write_text(loop_text().replace("CosimFxPlant.fmu", "Gone.fmu"))
    found = check(scenarios)
    capsys.readouterr()
    assert any(s.what == "error" and "FMU file not found: 'Gone.fmu'" in s.detail for s in found)


def test_check_fails_a_misspelled_scenario(scenarios, capsys):
    """A scenario with [[fmus]] for [[fmu]] still has scenario keys (duration, connection, ...):
    it must fail to load, not be skipped as a parameter file."""
    bad = scenarios / "typo.toml"
    bad.write_text((scenarios / "good.toml").read_text().replace("[[fmu]]", "[[fmus]]")
                   .replace("[fmu.", "[fmus."))
    for target, checked in ((bad, 1), (scenarios, 3)):
        found = check(target)
        out = capsys.readouterr().out
        errors = [s for s in found if s.what == "error"]
        assert len(errors) == 1 and errors[0].scenario == str(bad)
        assert "fmus" in errors[0].detail
        assert f"FAIL  {bad}" in out and f"{checked} scenario(s) checked" in out
        assert main(["check", str(target)]) == 1
        capsys.readouterr()
    check(bad, json=True)
    assert json.loads(capsys.readouterr().out)["scenarios"][0]["ok"] is False


def test_check_skips_parameter_files_and_fails_when_nothing_is_checked(tmp_path, capsys):
    d = tmp_path / "params"
    d.mkdir()
    (d / "gains.toml").write_text("# gains\n[ibw_pid]\nkp = 0.4\ntuning_rms_um = 0.02\n")
    (d / "ident.toml").write_text('fitted = "2026-12-14"\n[bouc_wen]\nd = 1.1\n'
                                  "[arx]\na = [1.0, -0.5]\n[fit]\nrms_um = 0.1\n")
    (d / "notes.csv").write_text("t,r\n0,0\n")
    found = check(d)
    out = capsys.readouterr().out
    assert f"skip  {d / 'gains.toml'} (not a scenario)" in out
    assert f"skip  {d / 'ident.toml'} (not a scenario)" in out
    assert "0 scenario(s) checked, 1 shortfall(s)" in out
    assert len(found) == 1 and found[0].what == "check" and "2 file(s) skipped" in found[0].detail
    assert main(["check", str(d)]) == 1
    capsys.readouterr()
    assert main(["check", str(d / "gains.toml")]) == 1
    assert "(not a scenario)" in capsys.readouterr().out
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["check", str(empty)]) == 1
    assert "no .toml files" in capsys.readouterr().out


def test_check_of_a_missing_path_is_bad_input_before_any_run(tmp_path, capsys, monkeypatch):
    import cosim.check
    monkeypatch.setattr(cosim.check, "check_one", lambda *a: pytest.fail("checked a file"))
    missing = tmp_path / "no-such-folder"
    with pytest.raises(ScenarioError, match="no such file or folder"):
        check(missing)
    for extra in ([], ["--json"], ["--junit", str(tmp_path / "r.xml")]):
        assert main(["check", str(missing), *extra]) == 2
        out, err = capsys.readouterr()
        assert out == "" and len(err.strip().splitlines()) == 1, (out, err)
        assert str(missing) in err and "scenario file" in err and "folder" in err
    assert not (tmp_path / "r.xml").exists()


def test_check_stopped_by_a_signal_is_one_line(scenarios, tmp_path, capsys, monkeypatch):
    import cosim.check
    from cosim.master import Interrupted

    def stopped(*a):
        raise Interrupted(15)
    monkeypatch.setattr(cosim.check, "check_one", stopped)
    assert main(["check", str(scenarios), "--junit", str(tmp_path / "r.xml")]) == 143
    out, err = capsys.readouterr()
    assert out == "" and err == ("python -m cosim.cli check: stopped by SIGTERM before the first "
                                 "step: nothing recorded; check stopped, no report written\n")
    assert not (tmp_path / "r.xml").exists()


def test_repo_scenarios_folder_skips_only_its_parameter_files():
    from cosim.check import files_to_check
    root = Path(__file__).resolve().parents[2] / "scenarios"
    files = files_to_check(root)
    skipped = [p for p, kind in files if kind == "parameters"]
    assert "gains.toml" in {p.name for p in skipped}
    # besides the root's parameter files: the Monte Carlo study (data for pmp compare, docs/scale.md)
    assert all(p.parent == root or p == root / "robustness" / "monte_carlo.toml"
               for p in skipped), "no scenario in tracking/, fig15/, ... skipped"
    assert sum(kind == "scenario" for _, kind in files) >= 80


def test_main_run_prints_the_paths_it_wrote(scenarios, tmp_path, capsys):
    sc = scenarios / "odd.toml"
    sc.write_text((scenarios / "good.toml").read_text().replace('name = "loop"',
                                                                'name = "sine 10 Hz/ibw"'))
    out_dir = tmp_path / "o"
    assert main(["run", str(sc), "--out", str(out_dir), "-q", "--duration", "0.02"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "written" in x)
    printed = [Path(p.strip()) for p in line.split("written:", 1)[1].split(",")]
    assert sorted(p.name for p in printed) == ["sine_10_Hz_ibw.csv", "sine_10_Hz_ibw.json",
                                                "sine_10_Hz_ibw.mat"]
    assert all(p.is_file() for p in printed)
    assert sorted(printed) == sorted(out_dir.iterdir())


def test_parsers_plug_into_another_cli():
    parser = argparse.ArgumentParser(prog="pmp")
    sub = parser.add_subparsers(dest="command", required=True)
    add_run_parser(sub)
    add_check_parser(sub)
    args = parser.parse_args(["run", "x.toml", "--set", "a.b=1", "--duration", "0.5"])
    assert args.func.__name__ == "handle_run" and args.set == ["a.b=1"] and args.duration == 0.5
    args = parser.parse_args(["check", "--json"])
    assert args.directory == "scenarios" and args.json


def test_standalone_module(scenarios, tmp_path):
    p = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(scenarios / "good.toml"),
                        "--out", str(tmp_path / "o"), "--duration", "0.01"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "loop: 100 samples" in p.stdout
    assert "not computed (error figures: nothing left after skipping 100 samples)" in p.stdout


def test_check_ok_lines_show_their_bounds(scenarios, capsys):
    check(scenarios)
    line = next(x for x in capsys.readouterr().out.splitlines() if "good.toml" in x)
    # three significant figures, each with its bound: "MAX 19.8 % <= 90.0, RMS 5.04 µm <= 50.0"
    m = re.fullmatch(r"ok    \S+good\.toml  MAX (\S+) % <= 90\.0, RMS (\S+) µm <= 50\.0", line)
    assert m, line
    assert all(len(x.replace(".", "").lstrip("0")) == 3 for x in m.groups()), line


def test_check_filter_and_workers(scenarios, capsys):
    """--filter picks files by name; --workers 2 gives the same report as one process."""
    assert main(["check", str(scenarios), "--filter", "good*", "--json"]) == 0
    one = json.loads(capsys.readouterr().out)
    assert [Path(s["scenario"]).name for s in one["scenarios"]] == ["good.toml"]
    assert main(["check", str(scenarios), "--filter", "nothing*"]) == 1
    assert "no scenario with [expect] or result set matching 'nothing*'" in capsys.readouterr().out
    assert main(["check", str(scenarios), "--json"]) == 1
    serial = json.loads(capsys.readouterr().out)
    assert main(["check", str(scenarios), "--json", "--workers", "2"]) == 1
    parallel = json.loads(capsys.readouterr().out)
    strip = [{k: v for k, v in s.items() if k != "time_s"} for s in serial["scenarios"]]
    assert strip == [{k: v for k, v in s.items() if k != "time_s"}
                     for s in parallel["scenarios"]]
    assert main(["check", str(scenarios), "--workers", "0"]) == 2


def test_check_junit_xml(scenarios, tmp_path, capsys):
    """JUnit XML: one testcase per file; the tight bound is a failure, files without [expect]
    and parameter files are skipped."""
    import xml.etree.ElementTree as ET
    out = tmp_path / "junit.xml"
    assert main(["check", str(scenarios), "--junit", str(out)]) == 1
    suite = ET.parse(out).getroot()
    assert suite.tag == "testsuite" and suite.get("tests") == "4"
    assert (suite.get("failures"), suite.get("skipped")) == ("1", "2")
    cases = {c.get("name"): c for c in suite.iter("testcase")}
    assert set(cases) == {"good.toml", "tight.toml", "plain.toml", "ident.toml"}
    fail = cases["tight.toml"].find("failure")
    assert "expect.rms_um" in fail.get("message") and "exceeds 0.001" in fail.get("message")
    assert cases["plain.toml"].find("skipped").get("message") == "no [expect]"
    assert "RMS" in cases["good.toml"].find("system-out").text
    capsys.readouterr()
    assert main(["check", str(scenarios), "--junit", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err


def test_engine_registry(scenarios, tmp_path, capsys):
    """`run --engine NAME` picks a callable(scenario, **kw) -> Result from the registry the
    caller passes; the CLI writes what it returns."""
    from cosim import run
    used = []

    def traced(sc, **kw):
        used.append((sc.name, sorted(kw)))
        return run(sc, **kw)
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    add_run_parser(sub, engines={"fmu": run, "traced": traced})
    args = parser.parse_args(["run", str(scenarios / "good.toml"), "--engine", "traced", "-o",
                              str(tmp_path / "o"), "-q"])
    assert args.func(args) == 0
    assert used == [("loop", ["progress"])]
    assert (tmp_path / "o" / "loop.json").is_file()
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "x.toml", "--engine", "nosuch"])
    assert "invalid choice: 'nosuch'" in capsys.readouterr().err
