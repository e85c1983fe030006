"""Prefect's test harness, waiting for its temporary server as long as the stages do."""

from prefect.testing.utilities import prefect_test_harness


def prefect_harness():
    # None: PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS (conftest), not the harness's 30 s, which ran
    # out while a pipeline run shared the cores
    return prefect_test_harness(server_startup_timeout=None)
