import pytest

from tests.prefect_harness import prefect_harness


@pytest.fixture(scope="module")
def prefect():
    """A Prefect test server for the tests that run the episode stages' flows, one per module."""
    with prefect_harness():
        yield
