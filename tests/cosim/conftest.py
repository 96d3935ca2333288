"""The master's own test FMUs (tests/cosim/fixtures), built once per test session."""
import pytest

from tests.cosim.fixtures.cosim_fixtures import build_fixture_fmus


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    """{script name: path} of the fixture FMUs: a first-order plant, a P controller, a probe."""
    return build_fixture_fmus(tmp_path_factory.getbasetemp() / "cosim_fmus")
