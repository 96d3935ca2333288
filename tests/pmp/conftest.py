"""Fixtures of the pmp tests: the environment `pmp doctor` prints for a C host (fmusim itself is
tests/conftest.py's session fixture)."""
import os

import pytest


@pytest.fixture(scope="session")
def host_env():
    """os.environ plus the lines `pmp doctor` prints (LD_PRELOAD, PYTHONHOME, PYTHONPATH)."""
    from pmp.doctor import diagnose
    rep = diagnose()
    assert rep.ok, rep.checks
    return {**os.environ, **rep.env}
