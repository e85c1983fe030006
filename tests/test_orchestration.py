"""A stage's process pins torch's vector code before torch loads, so another host trains the same bytes."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _stage_process(code: str, **env) -> str:
    clean = {k: v for k, v in os.environ.items() if k not in ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_CBWR")}
    out = subprocess.run(
        [sys.executable, "-c", "import pipeline.orchestration, torch\n" + code],
        cwd=ROOT,
        env={**clean, **env},
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.strip()


def test_a_stage_runs_torch_on_avx2_kernels():
    got = json.loads(
        _stage_process(
            "import json, os\n"
            "print(json.dumps([torch.backends.cpu.get_cpu_capability()]"
            " + [os.environ[k] for k in ('ATEN_CPU_CAPABILITY', 'ONEDNN_MAX_CPU_ISA', 'MKL_CBWR')]))"
        )
    )
    assert got[1:] == ["avx2", "AVX2", "AVX2"]
    assert got[0] in ("AVX2", "DEFAULT")  # DEFAULT: a host without AVX2; never AVX512 (what an unpinned host picks)


def test_a_researcher_can_choose_other_kernels():
    assert (
        _stage_process("import os; print(os.environ['ATEN_CPU_CAPABILITY'])", ATEN_CPU_CAPABILITY="default")
        == "default"
    )
