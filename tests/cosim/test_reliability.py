"""Faults on real processes (issue 12): SIGKILL between files, two concurrent runs, SIGTERM mid-run;
a run that never starts; bad output folders. On the fixture FMUs, so each takes a second or two."""
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from tests.cosim.fixtures.cosim_fixtures import loop_text

from cosim import Result
from cosim.check import check
from cosim.cli import main
from cosim.resultset import OutputError

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def scenario_file(tmp_path, fmus):
    """A scenario file with absolute FMU paths (child processes need no build folder)."""
    fx = fmus["cosim_fx_plant"].parent

    def make(duration=0.01, name="loop.toml"):
        text = loop_text(duration=duration)
        for f in ("CosimFxPControl.fmu", "CosimFxPlant.fmu"):
            text = text.replace(f'path = "{f}"', f'path = "{fx / f}"')
        p = tmp_path / name
        p.write_text(text)
        return p
    return make


def child(args, **kw):
    return subprocess.Popen([sys.executable, *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def wait_for(stream, marker, timeout=60):
    """Read `stream` (char by char: the progress line has no newline) until `marker` shows."""
    seen, found = [], threading.Event()

    def read():
        while not found.is_set():
            c = stream.read(1)
            if not c:
                return
            seen.append(c)
            if "".join(seen[-len(marker):]) == marker:
                found.set()
    threading.Thread(target=read, daemon=True).start()
    assert found.wait(timeout), f"{marker!r} not seen in: {''.join(seen)[-500:]}"


KILL_BETWEEN_FILES = """
import glob, sys, time
import cosim.setfiles as sf
from cosim import Scenario, run

def half_written_mat(result, f):  # the new CSV is complete (staged); the MAT only half written
    f.write(b"MATLAB 5.0 MAT-file, half")
    f.flush()
    for _ in range(3000):  # the two files are written side by side: wait for the CSV
        try:
            with open(glob.glob(sys.argv[2] + "/.loop.csv.*.tmp")[0]) as fh:
                if sum(1 for _ in fh) == 201:
                    break
        except (OSError, IndexError):
            pass
        time.sleep(0.01)
    print("between files", flush=True)
    time.sleep(60)

sf._write_mat = half_written_mat
run(Scenario.load(sys.argv[1]).with_duration(0.02).with_name("loop"), sys.argv[2])
"""


def test_sigkill_between_files_keeps_the_earlier_set(scenario_file, tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(scenario_file(0.01)), "-o", str(out), "-q"]) == 0
    assert Result.load(out / "loop.json").n == 100
    p = child(["-c", KILL_BETWEEN_FILES, str(scenario_file(0.01)), str(out)])
    assert p.stdout.readline().strip() == "between files"
    p.send_signal(signal.SIGKILL)
    p.wait(30)
    names = sorted(x.name for x in out.iterdir())
    # the new files were staged under temp names: the earlier set is untouched and still loads
    assert Result.load(out / "loop.json").n == 100
    assert np.loadtxt(out / "loop.csv", delimiter=",", skiprows=1).shape[0] == 100
    assert any(n.startswith(".loop.mat.") and n.endswith(".tmp") for n in names), names
    assert any(n.startswith(".loop.csv.") and n.endswith(".tmp") for n in names), names
    # the next run of that name: the killed run's lock and temp file are gone, the set is whole
    assert main(["run", str(scenario_file(0.01)), "-o", str(out), "-q"]) == 0
    assert sorted(x.name for x in out.iterdir()) == ["loop.csv", "loop.json", "loop.mat"]
    assert Result.load(out / "loop").n == 100


def test_a_mixed_set_is_refused(scenario_file, tmp_path, capsys):
    """One run's CSV beside another's manifest: Result.load and check both refuse it."""
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["run", str(scenario_file(0.01)), "-o", str(a), "-q"]) == 0
    assert main(["run", str(scenario_file(0.02)), "-o", str(b), "-q"]) == 0
    res = Result.load(a / "loop.mat")
    assert res.complete and res.n == 100 and res.scenario is not None
    table = np.loadtxt(a / "loop.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(table[:, 1:], res.data)  # CSV and MAT hold the same numbers
    shutil.copy(b / "loop.csv", a / "loop.csv")
    with pytest.raises(OutputError, match=r"loop.csv: does not match loop.json"):
        Result.load(a / "loop.json")
    capsys.readouterr()
    found = check(a)
    assert [s.what for s in found] == ["result set"] and "does not match" in found[0].detail
    assert "FAIL" in capsys.readouterr().out
    assert check(b) == []


def test_a_malformed_manifest_is_refused_in_one_line(tmp_path, capsys):
    """A manifest whose file entry is not {name, bytes, sha256} (edited by hand, another tool's
    JSON): refused as a set, not a KeyError."""
    (tmp_path / "x.json").write_text('{"files": {"csv": {"nam": "x.csv"}}, "signals": []}')
    with pytest.raises(OutputError, match=r"x.json: files.csv: expected \{name, bytes, sha256\}"):
        Result.load(tmp_path / "x.json")
    found = check(tmp_path)
    assert [s.what for s in found] == ["result set"] and "files.csv" in found[0].detail
    assert "FAIL" in capsys.readouterr().out


def test_second_concurrent_run_fails_and_sigterm_keeps_the_samples(scenario_file, tmp_path):
    """Run 1 holds the set's lock: run 2 of the same name fails at once (exit 2, one line).
    SIGTERM mid-run: run 1 writes what it recorded, marked incomplete, and exits 143."""
    out = tmp_path / "out"
    sc = scenario_file(30.0)
    first = child(["-m", "cosim.cli", "run", str(sc), "-o", str(out), "--progress"])
    wait_for(first.stderr, "[cosim] loop [")
    second = child(["-m", "cosim.cli", "run", str(sc), "-o", str(out), "-q"])
    _, err = second.communicate(timeout=60)
    assert second.returncode == 2
    assert err.strip().splitlines() == [f"python -m cosim.cli run: error: {out / 'loop'}: another run (pid {first.pid}) "
                                        "is writing this result set; wait for it to end or "
                                        "choose another output folder"]
    first.send_signal(signal.SIGTERM)
    rest = first.stderr.read()
    assert first.wait(60) == 143, rest
    assert "stopped: stopped by SIGTERM at t = " in rest
    res = Result.load(out / "loop.incomplete.json")
    assert not res.complete and 0 < res.n < 300000 and res.n % 1000 == 0
    assert res.metadata["stopped"] == "SIGTERM"
    assert sorted(x.name for x in out.iterdir()) == ["loop.incomplete.csv",
                                                      "loop.incomplete.json", "loop.incomplete.mat"]
    found = check(out)  # whole, yet not a pass: the run stopped early
    assert [s.what for s in found] == ["result set"]
    assert found[0].detail == f"incomplete (SIGTERM): {res.n} of 300000 samples recorded"


def test_a_run_that_never_starts_writes_nothing(scenario_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(scenario_file()), "-o", str(out), "--set", "plant.tau=0.0"]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == ["python -m cosim.cli run: error: plant (CosimFxPlant): parameter tau = 0 must be > 0"]
    assert not out.exists(), "no folder, no files"


@pytest.mark.parametrize("case, message", [
    ("file", "is a file"), ("under_file", "is a file"), ("dir_in_place", "is a folder")])
def test_output_paths_are_checked_before_the_run(scenario_file, tmp_path, capsys, case, message):
    out = tmp_path / "out"
    if case == "file":
        out.write_text("x")
    elif case == "under_file":
        out.write_text("x")
        out = out / "sub"
    else:
        (out / "loop.csv").mkdir(parents=True)
    assert main(["run", str(scenario_file()), "-o", str(out), "-q"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "", "nothing ran"
    assert len(captured.err.splitlines()) == 1 and message in captured.err, captured.err


def test_read_only_output_folder(scenario_file, tmp_path, capsys):
    if os.geteuid() == 0:  # root writes through the mode bits: use a folder no one can write
        out = Path("/proc/pmp-cosim-out")
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        out = ro / "out"
    assert main(["run", str(scenario_file()), "-o", str(out), "-q"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.splitlines()) == 1, captured.err
    assert str(out) in captured.err


def test_result_json_names_absolute_fmu_paths(scenario_file, tmp_path, monkeypatch, fmus):
    monkeypatch.chdir(tmp_path)
    sc = scenario_file()
    rel = Path(os.path.relpath(sc, tmp_path))
    assert main(["run", str(rel), "-o", "out", "-q",
                 "--build-dir", os.path.relpath(fmus["cosim_fx_plant"].parent)]) == 0
    meta = json.loads((tmp_path / "out" / "loop.json").read_text())
    paths = [Path(f["path"]) for f in meta["fmus"].values()]
    assert all(p.is_absolute() and p.is_file() for p in paths)
    assert Path(meta["scenario_file"]).is_absolute()
    assert set(meta["files"]) == {"csv", "mat"}
