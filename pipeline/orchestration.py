"""How a DVC stage runs a Prefect flow: quiet, local Prefect settings, params validated first,
outputs written atomically, the stage's wall time recorded under reports/timings/ and its packages under
reports/environment/."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

# Prefect reads these at import: no telemetry, a patient ephemeral server, no result persistence
# (every artifact is a DVC out, one cache).
for _key, _value in {
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "DO_NOT_TRACK": "1",
    "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "180",
    "PREFECT_RESULTS_PERSIST_BY_DEFAULT": "false",
    "PREFECT_LOGGING_LEVEL": "WARNING",
    "TOKENIZERS_PARALLELISM": "false",
    # spinning OpenMP threads slow training many times over when threads outnumber cores (docs/speed.md)
    "OMP_WAIT_POLICY": "PASSIVE",
    # the same vector code on every x86 host with AVX2 (torch's kernels, oneDNN, MKL's path), so the same
    # data give the same weights: unpinned, an AVX-512 host trained another planner (docs/reproducibility.md)
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "MKL_CBWR": "AVX2",
    "HF_HUB_OFFLINE": "1",
    "HF_DATASETS_OFFLINE": "1",
    "TRANSFORMERS_OFFLINE": "1",
}.items():
    os.environ.setdefault(_key, _value)

from pipeline.config import Params, load_params  # noqa: E402
from pipeline.provenance import environment  # noqa: E402

TIMINGS_DIR = Path("reports/timings")
ENVIRONMENTS_DIR = Path("reports/environment")


def run_stage(name: str, body: Callable[[Params], dict | None], params_path: str = "params.yaml") -> None:
    """Validate params.yaml, run `body(params)` (which calls the stage's Prefect flow), record wall time."""
    params = load_params(params_path)
    start = time.perf_counter()
    extra = body(params) or {}
    seconds = time.perf_counter() - start
    TIMINGS_DIR.mkdir(parents=True, exist_ok=True)
    (TIMINGS_DIR / f"{name}.json").write_text(
        json.dumps({"stage": name, "wall_seconds": round(seconds, 2), **extra}, indent=2) + "\n"
    )
    # what this run was made with, beside its reports: two runs' files say whether their environments matched
    ENVIRONMENTS_DIR.mkdir(parents=True, exist_ok=True)
    (ENVIRONMENTS_DIR / f"{name}.json").write_text(json.dumps(environment(), indent=2) + "\n")
    print(f"[{name}] done in {seconds:.1f}s")
