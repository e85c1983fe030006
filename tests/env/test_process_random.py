"""Importing the simulator leaves each process its own global random state (Prefect draws its API port from it)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _first_draw() -> str:
    code = "import random, pipeline.evaluation.runner; print(random.random())"
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True).stdout


def test_two_processes_that_import_the_simulator_draw_different_numbers():
    assert _first_draw() != _first_draw()
