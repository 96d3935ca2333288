"""The command line, the paper's experiments as scenarios, and the acceptance figures of issue 3."""
import json
import runpy
import shutil
import subprocess
import sys
from pathlib import Path

from cosim import Scenario, run
from pmp.cli import main
from pmp.experiments import FREQUENCIES
from pmp.paper import SCENARIOS, Comparison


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
    # the script as a user runs it: a file, not a module of a package
    script = runpy.run_path(str(SCENARIOS / "example_script.py"), run_name="example_script")
    res = script["main"](["--build-dir", str(fmu_dir)])
    assert res["RDI+MRAC"].rms_um < res["IBW+MRAC"].rms_um / 5


def test_every_scenario_file_matches_the_generator_script_and_loads(fmu_dir):
    # the generator is a script on top that nothing imports: run it as one
    done = subprocess.run([sys.executable, str(SCENARIOS / "generate.py"), "--check"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "82 of 82 scenario files match the generator" in done.stdout
    files = [p for group in ("table1", "tracking", "fig15", "robustness")
             for p in sorted((SCENARIOS / group).glob("*.toml"))]
    assert len(files) == 4 + 48 + 12 + 18
    for path in files:
        assert Scenario.load(path, build_dir=fmu_dir).expect, path


def test_generator_check_names_a_stale_file(tmp_path):
    # a copy of the scenarios folder with one file changed by hand: --check must name it, exit 1
    copy = tmp_path / "scenarios"
    shutil.copytree(SCENARIOS, copy, ignore=shutil.ignore_patterns("__pycache__"))
    edited = copy / "tracking" / "sine_10hz_icc.toml"
    edited.write_text(edited.read_text().replace("amplitude = 18.0", "amplitude = 17.0", 1))
    done = subprocess.run([sys.executable, str(copy / "generate.py"), "--check"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert "stale: scenarios/tracking/sine_10hz_icc.toml" in done.stdout
    assert "81 of 82" in done.stdout
