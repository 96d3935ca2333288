"""The command line, the paper's experiments as scenarios, and the acceptance figures of issue 3."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pmp.cli import main
from pmp.paper import SCENARIOS, Comparison, FREQUENCIES

REPO = Path(__file__).resolve().parents[2]


def test_pmp_build_writes_the_fmus(tmp_path, capsys):
    assert main(["build", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "PmpPlant.fmu").exists() and (tmp_path / "PmpController.fmu").exists()


def test_table1_rbw_beats_bw_at_every_frequency_and_the_gap_grows(fmu_dir):
    cmp = Comparison(fmu_dir)
    cmp.table1()
    bw = {r["frequency_hz"]: r["rms_error_um"] for r in cmp.rows if r["method"] == "bw"}
    rbw = {r["frequency_hz"]: r["rms_error_um"] for r in cmp.rows if r["method"] == "rbw"}
    gaps = [bw[f] - rbw[f] for f in FREQUENCIES]
    assert all(g > 0 for g in gaps), (bw, rbw)
    assert all(b > a for a, b in zip(gaps, gaps[1:])), gaps
    assert bw[100] > 1.0 and rbw[100] < 0.05  # the lag of G that the BW-only model lacks
    assert "Table 1" in cmp.table_text() and "[8.09/1.6079]" in cmp.table_text()


def test_rate_dependent_inverse_at_or_under_05um_on_100hz_sine(fmu_dir):
    from cosim import Scenario, run
    for c in ("rdi_pid", "rdi_mrac"):
        res = run(Scenario.load(SCENARIOS / "tracking" / f"sine_100hz_{c}.toml", build_dir=fmu_dir),
                  progress=False)
        assert res.metrics(actual="plant.y").rms_um <= 0.5


def test_pmp_check_passes_on_table1_and_lists_a_shortfall(fmu_dir, tmp_path, capsys):
    assert main(["check", str(SCENARIOS / "table1"), "--build-dir", str(fmu_dir), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    text = json.dumps(report)
    assert report["ok"] and len(report["scenarios"]) == 4 and "sine_100hz.toml" in text
    # tighten one bound below what the platform can do: check must fail and name it
    src = (SCENARIOS / "table1" / "sine_10hz.toml").read_text()
    lines = src.splitlines()
    i = max(j for j, l in enumerate(lines) if l.startswith("rms_um"))
    lines[i] = "rms_um = 0.0001"
    text = "\n".join(lines).replace('path = "PmpPlant.fmu"', f'path = "{fmu_dir / "PmpPlant.fmu"}"')
    text = text.replace('"../identified.toml"', f'"{SCENARIOS / "identified.toml"}"')
    (tmp_path / "tight.toml").write_text(text)
    assert main(["check", str(tmp_path), "--build-dir", str(fmu_dir)]) == 1
    out = capsys.readouterr().out
    assert "rms_um" in out and "tight" in out


def test_example_script_runs(fmu_dir):
    sys.path.insert(0, str(SCENARIOS))
    try:
        import example_script
        res = example_script.main(["--build-dir", str(fmu_dir)])
    finally:
        sys.path.remove(str(SCENARIOS))
    assert res["RDI+MRAC"].rms_um < res["IBW+MRAC"].rms_um / 5


def test_every_generated_scenario_parses_and_matches_the_generator(fmu_dir):
    from cosim import Scenario
    from scenarios.generate import all_scenarios
    from pmp.tuning import read_gains
    files = all_scenarios(read_gains())
    for rel, (text, _) in files.items():
        on_disk = (SCENARIOS / rel).read_text()
        assert on_disk.startswith(text), f"{rel} is stale: run python -m scenarios.generate"
        sc = Scenario.load(SCENARIOS / rel, build_dir=fmu_dir)
        assert sc.expect, rel
    assert len(files) == 4 + 48 + 12 + 18
