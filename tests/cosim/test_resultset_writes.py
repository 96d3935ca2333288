"""A new result never costs the old one (issue 20.1): a write that fails midway (`ulimit -f`, as
a full disk does) or is refused before its first byte (a .mat field name beyond 63 characters)
leaves the earlier set loading as before, and the new samples in `<name>.unsaved.*`; a device or
FIFO where a set's file goes is refused, never renamed over. Real processes where cheap."""
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from cosim import Result
from cosim.check import check
from cosim.cli import main
from cosim.resultset import OutputError
from fmus.pmp_model.files import WriteError

REPO = Path(__file__).resolve().parents[2]
LONG = "p" + "x" * 63  # an FMU instance name of 64 characters: a .mat field name too long


@pytest.fixture
def loop(tmp_path, fmus):
    """A scenario file of the fixture loop (absolute FMU paths), optionally renaming the plant."""
    from tests.cosim.fixtures.cosim_fixtures import loop_text

    def make(duration=0.01, plant="plant"):
        text = loop_text(duration=duration)
        for f in ("CosimFxPControl.fmu", "CosimFxPlant.fmu"):
            text = text.replace(f'path = "{f}"', f'path = "{fmus["cosim_fx_plant"].parent / f}"')
        text = text.replace('name = "plant"', f'name = "{plant}"').replace('"plant.', f'"{plant}.')
        p = tmp_path / f"{plant[:8]}-{duration}.toml"
        p.write_text(text)
        return p
    return make


def test_a_file_size_limit_keeps_the_earlier_set(loop, tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(loop(0.01)), "-o", str(out), "-q"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def limit():  # ulimit -f 600 (KiB): the FMUs unpack, the 2 s set's files do not fit
        resource.setrlimit(resource.RLIMIT_FSIZE, (600 << 10, 600 << 10))
    p = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(loop(2.0)), "-o", str(out),
                        "-q"], cwd=REPO, capture_output=True, text=True, preexec_fn=limit,
                       timeout=120)
    assert p.returncode == 74, p.stderr  # its own code: not 2 (bad input)
    err = p.stderr.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert "loop.mat: needs at least" in err and "(ulimit -f)" in err  # refused before a byte
    assert "loop.csv: File too large" in err and f"the earlier set {out}/loop.json is kept" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # no temp file left either
    assert Result.load(out / "loop.json").n == 100


def test_a_mat_field_name_too_long_is_refused_before_the_run(loop, tmp_path, capsys):
    """A 64-character FMU instance name: one line before anything is run (no FMU loaded, the
    earlier set untouched), naming the instance and what MATLAB takes; --format csv runs it."""
    out = tmp_path / "out"
    assert main(["run", str(loop(0.01)), "-o", str(out), "-q"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    assert main(["run", str(loop(0.02, plant=LONG)), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert (f"error: {out}/loop.mat: .mat field name '{LONG}' (FMU instance '{LONG}') has 64 "
            "characters; MATLAB takes names of at most 63 letters, digits and underscores "
            "starting with a letter") in err and err.endswith("; nothing was run\n")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # the Python API too, before the master loads an FMU
    from cosim import Scenario, run
    with pytest.raises(OutputError, match="FMU instance 'pxx.*nothing was run"):
        run(Scenario.load(loop(0.02, plant=LONG)), out, progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # --format csv writes it; a complete run of the name supersedes the earlier set
    assert main(["run", str(loop(0.02, plant=LONG)), "-o", str(out), "-q", "--format", "csv"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["loop.csv", "loop.json"]


def test_a_mat_field_name_too_long_at_the_write_keeps_the_samples(loop, tmp_path):
    """A result written by hand (Result.write) whose names the run did not check: found before
    the .mat's first byte, the earlier set kept, the samples kept as the unsaved set."""
    from cosim import Scenario, run
    out = tmp_path / "out"
    assert main(["run", str(loop(0.01)), "-o", str(out), "-q"]) == 0
    res = run(Scenario.load(loop(0.02, plant=LONG)), progress=False)  # no folder: no check
    with pytest.raises(WriteError) as exc:
        res.write(out, name="loop")
    assert f"loop.mat: .mat field name '{LONG}' (FMU instance '{LONG}') has 64" in str(exc.value)
    assert f"the new samples are in {out}/loop.unsaved.json (csv; marked incomplete)" in str(exc.value)
    assert sorted(p.name for p in out.iterdir()) == [
        "loop.csv", "loop.json", "loop.mat", "loop.unsaved.csv", "loop.unsaved.json"]
    assert Result.load(out / "loop.json").n == 100  # the earlier set, as it was
    kept = Result.load(out / "loop.unsaved.json")
    assert kept.n == 200 and not kept.complete and f"{LONG}.y" in kept.signals
    found = check(out)  # CI sees it: a set whose write failed is not a pass
    assert [s.scenario for s in found] == [str(out / "loop.unsaved.json")]
    assert "write failed: " in found[0].detail


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_a_fifo_or_device_in_place_of_a_result_file_is_refused(loop, tmp_path, capsys, kind):
    out = tmp_path / "out"
    out.mkdir()
    target = out / "loop.csv"
    if kind == "fifo":
        os.mkfifo(target)
    else:
        target.symlink_to("/dev/null")  # as a device node would be (mknod needs root)
    assert main(["run", str(loop(0.01)), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    what = "a FIFO" if kind == "fifo" else "a character device"
    assert f"{target}: is {what}, not a regular file" in err
    assert sorted(p.name for p in out.iterdir()) == ["loop.csv"]  # nothing run, nothing written
    assert (target.is_fifo() if kind == "fifo" else os.path.realpath(target) == "/dev/null")


@pytest.mark.parametrize("how", ["symlink", "hardlink"])
def test_a_lock_file_that_is_a_link_is_refused_and_its_target_untouched(loop, tmp_path, capsys,
                                                                        how):
    out = tmp_path / "out"
    out.mkdir()
    victim = tmp_path / "victim.txt"
    victim.write_text("precious data here\n")
    (out / ".loop.lock").symlink_to(victim) if how == "symlink" else os.link(victim,
                                                                              out / ".loop.lock")
    assert main(["run", str(loop(0.01)), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert f"{out}/.loop.lock: is " in err and "remove it and run again" in err
    assert victim.read_text() == "precious data here\n"  # no PID written over it
    assert sorted(p.name for p in out.iterdir()) == [".loop.lock"]


def test_an_output_file_that_is_a_fifo_or_device_is_written_through(tmp_path):
    import threading

    from pmp.cli import main as pmp_main
    null = tmp_path / "null"
    null.symlink_to("/dev/null")  # `-o /dev/null`, without touching the machine's own
    assert pmp_main(["rig", "describe", "-o", str(null)]) == 0
    assert os.path.realpath(null) == "/dev/null" and null.is_char_device()
    fifo = tmp_path / "desc.fifo"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    assert pmp_main(["rig", "describe", "-o", str(fifo)]) == 0
    reader.join(30)
    assert fifo.is_fifo() and got[0].startswith(b"<?xml") and b"dcpSlaveDescription" in got[0]
