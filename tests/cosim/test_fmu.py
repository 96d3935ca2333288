"""An FMU whose shared library is missing or not named after its model identifier (FMI 2.0 sec.
2.3) is one line, found by `pmp info` and when the scenario loads, before any run: not fmpy's
traceback from a temporary folder at run time (issue 20.8)."""
import zipfile

import pytest

from tests.cosim.fixtures.cosim_fixtures import loop_text

from cosim.cli import main
from pmp.cli import main as pmp_main


def _renamed(src, dst, old, new):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as z:
        for i in zin.infolist():
            if i.filename != old or new is not None:
                z.writestr(new if i.filename == old else i.filename, zin.read(i.filename))
    return dst


@pytest.mark.parametrize("new, holds", [("binaries/linux64/Plant.so", "binaries/linux64/Plant.so"),
                                        (None, "binaries/win64/CosimFxPlant.dll")])
def test_a_missing_or_misnamed_binary_is_one_line_before_the_run(fmus, tmp_path, capsys, new,
                                                                 holds):
    lib = "binaries/linux64/CosimFxPlant.so"
    with zipfile.ZipFile(fmus["cosim_fx_plant"]) as z:
        assert lib in z.namelist()  # the fixture as built
    bad = _renamed(fmus["cosim_fx_plant"], tmp_path / "Bad.fmu", lib, new)
    assert pmp_main(["info", str(bad)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith(f"pmp info: error: {bad}: no shared library "
                                                   f"{lib} for this machine")
    assert holds in err
    text = loop_text(duration=0.01).replace('path = "CosimFxPlant.fmu"', f'path = "{bad}"')
    text = text.replace('path = "CosimFxPControl.fmu"',
                        f'path = "{fmus["cosim_fx_pcontrol"]}"')
    (tmp_path / "loop.toml").write_text(text)
    assert main(["run", str(tmp_path / "loop.toml"), "-o", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "fmu[1].path: " in err and "no shared library" in err
    assert not (tmp_path / "out").exists()  # nothing run, nothing written


def test_fmus_unpacked_by_a_sigkilled_run_are_swept_by_the_next(fmus, tmp_path):
    """No debris (issue 20.10): a SIGKILL'd run cannot remove its unpacked FMUs; the next process
    that unpacks one removes the folders of processes that are gone, and only those."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path
    repo = Path(__file__).resolve().parents[2]
    text = loop_text(duration=30.0)
    for f in ("CosimFxPControl.fmu", "CosimFxPlant.fmu"):
        text = text.replace(f'path = "{f}"', f'path = "{fmus["cosim_fx_plant"].parent / f}"')
    (tmp_path / "loop.toml").write_text(text)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    p = subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", str(tmp_path / "loop.toml"),
                          "--no-write", "-q"], cwd=repo, env=env)
    deadline = time.monotonic() + 60
    while len(list(tmp.glob(f"pmp-fmu-{p.pid}-*"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(list(tmp.glob(f"pmp-fmu-{p.pid}-*"))) == 2  # both FMUs unpacked
    time.sleep(0.5)
    p.send_signal(signal.SIGKILL)
    p.wait(30)
    assert len(list(tmp.glob(f"pmp-fmu-{p.pid}-*"))) == 2  # left behind by the kill
    live = tmp / f"pmp-fmu-{os.getpid()}-keep"  # a live process's folder stays
    live.mkdir()
    q = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(tmp_path / "loop.toml"),
                        "--duration", "0.01", "--no-write", "-q"], cwd=repo, env=env,
                       capture_output=True, text=True, timeout=120)
    assert q.returncode == 0, q.stderr
    assert sorted(d.name for d in tmp.iterdir()) == [live.name]  # the next run's own are gone too
