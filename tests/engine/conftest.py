"""The master's fixture FMUs (tests/cosim/fixtures): FMUs that are not the project's, for the
fast engine's fallback."""
import pytest

from tests.cosim.fixtures.cosim_fixtures import build_fixture_fmus


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    """{script name: path} of the fixture FMUs (the same folder as tests/cosim's fixture)."""
    return build_fixture_fmus(tmp_path_factory.getbasetemp() / "cosim_fmus")
