"""CI cannot pass a broken run (issue 20.5): `check DIR` re-checks a result set's figures against
its scenario's [expect]; a truncated manifest, orphan data files, a manifest naming a file
outside its folder and anything that is not a regular file are shortfalls, never skipped;
`run` prints the shortfalls of its own bounds and exits 1 on them with --check."""
import json
import os
import shutil

import pytest

from tests.cosim.fixtures.cosim_fixtures import loop_text

from cosim.check import check
from cosim.cli import main

TIGHT = '\n[expect]\nactual = "plant.y"\nrms_um = 0.001\n'  # the loop misses it by far


@pytest.fixture
def scenario(tmp_path, fmus):
    def make(extra="", name="loop.toml"):
        text = loop_text(duration=0.03, extra=extra)
        for f in ("CosimFxPControl.fmu", "CosimFxPlant.fmu"):
            text = text.replace(f'path = "{f}"', f'path = "{fmus["cosim_fx_plant"].parent / f}"')
        p = tmp_path / name
        p.write_text(text)
        return p
    return make


def test_run_prints_its_shortfalls_and_check_of_the_set_fails(scenario, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(scenario(TIGHT)), "-o", str(out), "-q"]) == 0  # reports, writes
    said = capsys.readouterr().out
    assert "  shortfall: " in said and "expect.rms_um = " in said and "exceeds 0.001" in said
    assert main(["run", str(scenario(TIGHT)), "-o", str(out), "-q", "--check"]) == 1
    capsys.readouterr()
    found = check(out)  # the set's files match its manifest, but its bound is missed
    text = capsys.readouterr().out
    assert [s.what for s in found] == ["expect.rms_um"] and found[0].bound == 0.001
    assert found[0].value > 0.001 and f"FAIL  {out}/loop.json  MAX 19.8 %, RMS 5.04 µm <= 0.001" in text
    assert main(["check", str(out)]) == 1
    # a passing set passes, with its figures shown
    assert main(["run", str(scenario('\n[expect]\nactual = "plant.y"\nrms_um = 50\n')), "-o",
                 str(tmp_path / "ok"), "-q", "--check"]) == 0
    capsys.readouterr()
    assert check(tmp_path / "ok") == [] and "ok    " in capsys.readouterr().out


def _one(found, what="result set"):
    assert len(found) == 1 and found[0].what == what, found
    return found[0].detail


def test_what_a_failed_write_leaves_is_a_shortfall(scenario, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(scenario()), "-o", str(out), "-q"]) == 0
    manifest = out / "loop.json"
    text = manifest.read_text()
    manifest.write_text(text[:len(text) // 2])  # a truncated manifest
    assert "not a readable result manifest" in _one(check(out))
    manifest.unlink()  # data files with no manifest at all
    found = check(out)
    assert sorted(s.scenario for s in found) == [str(out / "loop.csv"), str(out / "loop.mat")]
    assert all("no manifest lists" in s.detail for s in found)
    manifest.write_text(text)
    shutil.copy(out / "loop.csv", out / "other.csv")  # a stray file beside a whole set
    assert str(out / "other.csv") == check(out)[0].scenario
    (out / "other.csv").unlink()
    doc = json.loads(text)
    doc["files"]["csv"]["name"] = "../elsewhere/loop.csv"
    manifest.write_text(json.dumps(doc))
    assert "names a file outside its folder" in _one(check(out))
    capsys.readouterr()


def test_a_fifo_named_toml_is_a_shortfall_not_a_hang(scenario, tmp_path, capsys):
    d = tmp_path / "scenarios"
    d.mkdir()
    shutil.copy(scenario('\n[expect]\nactual = "plant.y"\nrms_um = 50\n'), d / "good.toml")
    os.mkfifo(d / "pipe.toml")
    found = check(d)  # returns: the FIFO is never opened
    assert [s.scenario for s in found] == [str(d / "pipe.toml")]
    assert found[0].detail == "is a FIFO, not a regular file: not opened, not checked"
    assert main(["check", str(d / "pipe.toml")]) == 1
    capsys.readouterr()


def dies_on_b(name):
    """A check job in a worker process: 'b' kills its own process, as the OOM killer would."""
    if name == "b":
        os._exit(137)
    return {"scenario": name, "ok": True}


def test_a_worker_lost_in_check_workers_is_a_failed_row_and_the_report_is_made():
    from cosim.check import in_processes
    report = in_processes(dies_on_b, [("a",), ("b",), ("c",), ("d",)], 2)
    assert [e["scenario"] for e in report] == ["a", "b", "c", "d"]
    assert [e["ok"] for e in report] == [True, False, True, True]
    assert "its worker process died while checking it" in report[1]["shortfalls"][0]["detail"]
