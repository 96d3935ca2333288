"""`pmp` as one command line (issue 12, items 5, 9, 10): output paths checked before any work,
one line and exit 2 for bad input, the same -o/--out everywhere, help for everything, and one
FMU build folder that does not follow the current folder and holds only what a command runs."""
import argparse
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import fmus.build
from pmp import cli, paper
from pmp.cli import main, make_parser
from pmp.experiments import FREQUENCIES
from pmp.paper import Comparison, report
from pmp.pipeline import check_outputs

REPO = Path(__file__).resolve().parents[2]
PLANT_ONLY = '''name = "plant_only"
duration = 0.01
[[fmu]]
name = "plant"
path = "PmpPlant.fmu"
[reference]
kind = "sine"
amplitude = 1.0
frequency = 10.0
to = "plant.u"
'''


def _one_error_line(capsys, command):
    err = [line for line in capsys.readouterr().err.strip().splitlines()
           if not line.startswith("building ")]  # a rebuild when a source changed meanwhile
    assert len(err) == 1, err
    assert err[0].startswith(f"pmp {command}: error: "), err  # one prefix for every command
    assert "Traceback" not in err[0]
    return err[0]


# ---- item 5: output paths before work -----------------------------------------------------------
@pytest.fixture
def bad_outputs(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    folder_for_csv = tmp_path / "res"
    (folder_for_csv / "comparison.csv").mkdir(parents=True)
    return {"is a file": (a_file, "is a file"),
            "under a file": (a_file / "sub", "a_file is a file"),
            "read-only": (Path("/sys/pmp-out"), "cannot write in /sys"),
            "result file is a folder": (folder_for_csv, "comparison.csv: is a folder")}


def test_check_of_a_missing_path_is_one_line_exit_2(tmp_path, capsys):
    missing = tmp_path / "nonexistent"
    assert main(["check", str(missing)]) == 2
    line = _one_error_line(capsys, "check")
    assert f"{missing}: no such file or folder" in line and "scenario file" in line


@pytest.mark.parametrize("command", ["compare", "pipeline"])
def test_bad_output_folder_is_one_line_exit_2_before_any_run(command, bad_outputs, capsys,
                                                             monkeypatch):
    def no_work(*a, **k):
        raise AssertionError("work started before the output folder was checked")
    monkeypatch.setattr(fmus.build, "build_all", no_work)
    monkeypatch.setattr(paper.Comparison, "run_all", no_work)
    for case, (out, said) in bad_outputs.items():
        assert main([command, "-o", str(out)]) == 2, case
        assert said in _one_error_line(capsys, command), case


def test_pipeline_accepts_its_own_output_folder_again(tmp_path):
    # a second `pmp pipeline -o SAME` must pass the check: recordings/ is a folder there
    (tmp_path / "recordings").mkdir()
    (tmp_path / "recordings" / "sine_1hz.csv").write_text("t,u,y\n")
    (tmp_path / "comparison.csv").write_text("x\n")
    check_outputs(tmp_path)
    (tmp_path / "recordings" / "sweep_1_100hz.csv").mkdir()
    with pytest.raises(ValueError, match="sweep_1_100hz.csv: is a folder"):
        check_outputs(tmp_path)
    (tmp_path / "x").write_text("")
    with pytest.raises(ValueError, match="is a file"):
        check_outputs(tmp_path / "x")


def test_run_and_identify_check_their_output_first(fmu_dir, bad_outputs, tmp_path, capsys,
                                                   monkeypatch):
    monkeypatch.setenv("PMP_BUILD_DIR", str(fmu_dir))
    scenario = tmp_path / "plant_only.toml"
    scenario.write_text(PLANT_ONLY)
    a_file = bad_outputs["is a file"][0]
    for case, named in (("is a file", a_file), ("under a file", a_file), ("read-only", "/sys")):
        out, _ = bad_outputs[case]
        assert main(["run", str(scenario), "-q", "-o", str(out)]) == 2, case
        assert str(named) in _one_error_line(capsys, "run"), case
        # identify: the output file is checked before the recordings are even read
        assert main(["identify", "no_sine.csv", "no_sweep.csv", "-o", str(out / "p.toml")]) == 2
        assert "no_sine.csv" not in _one_error_line(capsys, "identify"), case
    assert not list(tmp_path.glob("**/plant_only*.csv"))  # nothing ran


def test_tune_and_build_check_their_output_first(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "tune_all", lambda: pytest.fail("tuned before the check"))
    assert main(["tune", "-o", str(tmp_path)]) == 2
    assert "is a folder; an output file is expected" in _one_error_line(capsys, "tune")
    monkeypatch.setattr(fmus.build, "build_fmu", lambda *a: pytest.fail("built before the check"))
    (tmp_path / "a_file").write_text("x")
    assert main(["build", "-o", str(tmp_path / "a_file")]) == 2
    assert "is a file; an output folder is expected" in _one_error_line(capsys, "build")


# ---- compare --json: JSON only on stdout ---------------------------------------------------------
def test_compare_json_prints_only_json_on_stdout(fmu_dir, tmp_path, capsys):
    cmp = Comparison(fmu_dir)
    cmp.table1()
    report(cmp, tmp_path, as_json=True)
    captured = capsys.readouterr()
    rows = json.loads(captured.out)["rows"]  # the whole of stdout is one JSON document
    assert [r["frequency_hz"] for r in rows if r["method"] == "rbw"] == list(FREQUENCIES)
    assert "written: " in captured.err and str(tmp_path / "comparison.csv") in captured.err


# ---- item 9: one CLI ----------------------------------------------------------------------------
def _subparsers(parser):
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help for c in action._choices_actions}
    return action.choices, helps


def _check_options(name, p):
    for a in p._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        if isinstance(a, argparse._SubParsersAction):  # pmp rig serve|describe: each in turn
            commands, helps = _subparsers(p)
            for sub, q in commands.items():
                assert helps[sub], f"pmp {name} {sub}"
                _check_options(f"{name} {sub}", q)
            continue
        assert a.help and a.help != argparse.SUPPRESS, f"pmp {name} {a.option_strings or a.dest}"
        assert str(REPO) not in str(a.default), f"pmp {name} {a.dest}: {a.default}"
        assert str(REPO) not in a.help, f"pmp {name} {a.dest}: {a.help}"


def test_every_subcommand_and_option_has_help_and_no_source_path_default():
    commands, helps = _subparsers(make_parser())
    assert {"build", "tune", "run", "check", "compare", "identify", "pipeline"} <= set(commands)
    for name, p in commands.items():
        assert helps[name] and "\n" not in helps[name], name  # one line in `pmp --help`
        _check_options(name, p)


WRITES_FOLDER = {"build", "run", "compare", "pipeline", "sweep"}
WRITES_FILE = {"tune", "identify", "export"}


def test_o_means_the_output_folder_or_file_and_out_is_its_alias_everywhere():
    commands, _ = _subparsers(make_parser())
    for name in (WRITES_FOLDER | WRITES_FILE) & set(commands):
        opts = {s: a for a in commands[name]._actions for s in a.option_strings}
        assert "-o" in opts and "--out" in opts and opts["-o"] is opts["--out"], name
        kind = "folder" if name in WRITES_FOLDER else "file"
        assert kind in opts["-o"].help.lower(), f"pmp {name} -o: {opts['-o'].help}"


def test_version():
    done = subprocess.run([sys.executable, "-m", "pmp.cli", "--version"], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0 and done.stdout.strip() == f"pmp-cosim {fmus.build.package_version()}"


# ---- item 10: the FMU build folder --------------------------------------------------------------
def test_default_build_folder_is_in_the_home_cache_and_not_the_current_folder(tmp_path, monkeypatch):
    monkeypatch.delenv("PMP_BUILD_DIR", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    seen = set()
    for cwd in (tmp_path, tmp_path / "elsewhere"):
        cwd.mkdir(exist_ok=True)
        monkeypatch.chdir(cwd)
        seen.add(fmus.build.default_build_dir())
    (where,) = seen
    assert where.parent == tmp_path / "home" / ".cache" / "pmp-cosim"
    assert where.name == (f"fmus-{fmus.build.package_version()}-"
                          f"{fmus.build.sources_digest()[:12]}")
    monkeypatch.setenv("PMP_BUILD_DIR", "rel/fmus")
    assert fmus.build.default_build_dir() == cwd / "rel" / "fmus"  # made absolute once


def test_run_builds_only_the_fmus_its_scenario_runs_into_the_build_folder(tmp_path, monkeypatch,
                                                                          capsys):
    build = tmp_path / "fmus"
    monkeypatch.setenv("PMP_BUILD_DIR", str(build))
    scenario = tmp_path / "plant_only.toml"
    scenario.write_text(PLANT_ONLY)
    assert main(["run", str(scenario), "-o", str(tmp_path / "runs"), "-q"]) == 0
    assert sorted(p.name for p in build.iterdir()) == ["PmpPlant.fmu"]
    assert "plant_only: 100 samples" in capsys.readouterr().out


def test_identify_on_recordings_builds_no_fmu(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PMP_BUILD_DIR", str(tmp_path / "fmus"))
    for name in ("a.csv", "b.csv"):
        (tmp_path / name).write_text("t,u,y\n0,0,0\n")  # too short: identify refuses it
    assert main(["identify", str(tmp_path / "a.csv"), str(tmp_path / "b.csv"),
                 "-o", str(tmp_path / "p.toml")]) == 2
    assert not (tmp_path / "fmus").exists()


def test_a_folder_scenario_or_a_file_out_is_refused_before_any_build(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PMP_BUILD_DIR", str(tmp_path / "fmus"))
    for argv in (["run", "scenarios/fig15"], ["export", "scenarios/fig15", "-o", "x.fmu"]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.endswith("scenarios/fig15: is a folder; a scenario file is expected"), err
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    assert main(["run", "scenarios/fig15/damped_sine_icc.toml", "-o", str(a_file)]) == 2
    assert capsys.readouterr().err.strip().endswith("is a file; an output folder is expected")
    assert not (tmp_path / "fmus").exists()


def test_fmus_named_reads_the_fmu_tables_of_scenarios():
    assert cli.fmus_named([REPO / "scenarios" / "table1"]) == ["PmpPlant"]
    assert cli.fmus_named([REPO / "scenarios" / "tracking" / "sine_1hz_icc.toml"]) == \
        ["PmpPlant", "PmpController"]
    assert cli.fmus_named([REPO / "scenarios" / "gains.toml", REPO / "no.csv"]) == []


def test_compare_and_pipeline_take_the_build_folder_from_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("PMP_BUILD_DIR", str(tmp_path / "fmus"))
    built = []
    monkeypatch.setattr(fmus.build, "build_all", lambda out, names: built.append((out, names)))

    class Stop(Exception):
        pass

    def stop(self, *a, **k):
        raise Stop(self.build_dir)
    monkeypatch.setattr(paper.Comparison, "run_all", stop)
    with pytest.raises(Stop) as info:
        paper.compare(out_dir=tmp_path / "out")
    assert info.value.args[0] == tmp_path / "fmus"
    assert built == [(tmp_path / "fmus", ["PmpPlant", "PmpController"])]


def test_the_pmp_executable_is_main_then_its_objects_frozen_out_of_the_last_collection(tmp_path):
    # console() (the `pmp` script's entry, pyproject.toml) returns main()'s code after gc.freeze:
    # the interpreter's final collection then skips what a large command left behind
    code = ("import gc, sys\nfrom pmp.cli import console\n"
            "sys.argv = ['pmp', 'check', sys.argv[1]]\n"
            "got = console()\nprint(got, gc.get_freeze_count() > 1000)\n")
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "nothing")],
                       capture_output=True, text=True, timeout=120)
    assert p.stdout.split() == ["2", "True"], (p.stdout, p.stderr)  # a missing path: exit 2
    assert "nothing" in p.stderr and p.stderr.count("\n") == 1
    scripts = tomllib.loads((Path(__file__).parents[2] / "pyproject.toml").read_text())
    assert scripts["project"]["scripts"]["pmp"] == "pmp.cli:console"
