"""Fixtures of the top-level tests: fmusim (the Modelica Association's C host, built once per session
by the shared script; under CI=true a failed build FAILS the tests that need it) and the environment
`pmp doctor` prints for a C host."""
import os
import subprocess
from pathlib import Path

import pytest

BUILD_SCRIPT = Path(os.environ.get("PMP_FMUSIM_SCRIPT", "/work/shared/hosts/build-fmusim.sh"))


@pytest.fixture(scope="session")
def fmusim():
    """Path of the fmusim executable (build-fmusim.sh, ~30 s the first time, then reused)."""
    out = Path(os.environ.get("PMP_FMUSIM_BUILD", "/tmp/fmusim"))
    why = None
    if not BUILD_SCRIPT.exists():
        why = f"fmusim build script not found: {BUILD_SCRIPT}"
    else:
        proc = subprocess.run(["bash", str(BUILD_SCRIPT), str(out)], capture_output=True,
                              text=True, timeout=900)
        if proc.returncode != 0:
            why = f"build-fmusim.sh failed: {(proc.stderr or proc.stdout).strip().splitlines()[-1:]}"
    if why:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(why)
        pytest.skip(why)
    return Path(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="session")
def host_env():
    """os.environ plus the lines `pmp doctor` prints (LD_PRELOAD, PYTHONHOME, PYTHONPATH)."""
    from pmp.doctor import diagnose
    rep = diagnose()
    assert rep.ok, rep.checks
    return {**os.environ, **rep.env}
