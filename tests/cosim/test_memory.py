"""Memory is checked before the work (issue 20.6): a run whose buffers exceed the limit (an
option, else $PMP_MEMORY_LIMIT, else half the RAM) is refused in one line before anything is
sampled or allocated, on the FMU master and the fast engine alike, instead of growing to the OOM
killer. The long runs are tried under an address-space limit, so a regression fails, not the
machine."""
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from tests.cosim.fixtures.cosim_fixtures import loop_text

from cosim import memory
from cosim.cli import main

REPO = Path(__file__).resolve().parents[2]
TRACKING = REPO / "scenarios" / "tracking" / "sine_100hz_ibw_mrac.toml"


def test_sizes_parse_with_units_and_shares_and_refuse_the_rest(monkeypatch):
    assert memory.parse_size("512M") == 512_000_000 and memory.parse_size("1.5GiB") == 3 << 29
    assert memory.parse_size("2048") == 2048 and memory.parse_size("8g") == 8_000_000_000
    assert memory.parse_size("50%") == memory.ram_bytes() // 2
    for bad in ("lots", "-1G", "0", "5 parsecs"):
        with pytest.raises(ValueError, match=r"^--memory-limit "):
            memory.parse_size(bad)
    monkeypatch.delenv(memory.ENV, raising=False)
    assert memory.limit()[0] == int(memory.ram_bytes() * memory.DEFAULT_SHARE)


def _limited():  # 3 GiB of address space: a run that allocated its buffers would fail here
    resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))


@pytest.mark.parametrize("engine", ["fmu", "fast"])
def test_a_run_beyond_the_limit_is_refused_before_it_starts(engine, tmp_path, fmu_dir):
    p = subprocess.run([sys.executable, "-m", "pmp.cli", "run", str(TRACKING), "--duration",
                        "1e6", "--engine", engine, "-o", str(tmp_path / "out"), "-q",
                        "--build-dir", str(fmu_dir)], cwd=REPO, capture_output=True, text=True,
                       preexec_fn=_limited, timeout=300)
    assert p.returncode == 2, p.stderr
    line = p.stderr.strip().splitlines()[-1]
    assert line.startswith(f"pmp run: error: {TRACKING}: a run of 10000000000 steps x ")
    assert "TiB, more than the memory limit of " in line and "(half of this machine's" in line
    assert "Traceback" not in p.stderr and not (tmp_path / "out").exists()


def test_the_limit_is_an_option(tmp_path, fmus, capsys, monkeypatch):
    monkeypatch.setenv(memory.ENV, "50%")  # restored after the test: --memory-limit sets it
    text = loop_text(duration=0.5)
    for f in ("CosimFxPControl.fmu", "CosimFxPlant.fmu"):
        text = text.replace(f'path = "{f}"', f'path = "{fmus["cosim_fx_plant"].parent / f}"')
    (tmp_path / "loop.toml").write_text(text)
    args = ["run", str(tmp_path / "loop.toml"), "-o", str(tmp_path / "out"), "-q"]
    assert main([*args, "--memory-limit", "100K"]) == 2
    err = capsys.readouterr().err
    assert "a run of 5000 steps x 5 columns needs 391 KiB, more than the memory limit of " \
           "97.7 KiB ($PMP_MEMORY_LIMIT=100K)" in err
    assert main([*args, "--memory-limit", "1M"]) == 0
