import os
from pathlib import Path

import pytest

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")
# as the stages wait for it (pipeline.orchestration): a loaded machine starts uvicorn slowly
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "180")
# as pipeline.orchestration does for the stages: spinning OpenMP threads slow training many times over on a busy
# machine (set before any test module imports torch)
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

REPO = Path(__file__).resolve().parents[1]
SCENES = REPO.parent / "shared" / "virtualhome" / "scenes"


@pytest.fixture(scope="session")
def scenes_dir() -> Path:
    assert SCENES.is_dir(), f"the shared apartments are expected at {SCENES}"
    return SCENES


@pytest.fixture(scope="session")
def apartment1(scenes_dir) -> Path:
    return scenes_dir / "TrimmedTestScene1_graph.json"
