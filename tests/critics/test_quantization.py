"""Int8 Linear layers with per-token activation scales: a row's output does not depend on its batch."""

import pytest
import torch

from pipeline.critics.quantization import Int8Linear, quantize_int8


@pytest.fixture(scope="module")
def linear():
    torch.manual_seed(0)
    return torch.nn.Linear(64, 48)


def test_a_row_gives_the_same_bits_alone_and_in_any_batch(linear):
    q = Int8Linear(linear)
    rows = torch.randn(9, 64)
    rows[3] *= 50.0  # one large row: a scale shared by the batch would coarsen every other row
    batched = q(rows)
    for i in range(len(rows)):
        assert torch.equal(q(rows[i : i + 1])[0], batched[i])
    assert torch.equal(q(rows.reshape(3, 3, 64)).reshape(9, 48), batched)  # leading dims are rows too


def test_close_to_the_float_layer(linear):
    q = Int8Linear(linear)
    x = torch.randn(32, 64)
    with torch.no_grad():
        ref = linear(x)
    err = (q(x) - ref).abs().max() / ref.abs().max()
    assert err < 0.03


def test_a_zero_row_gives_the_bias(linear):
    q = Int8Linear(linear)
    out = q(torch.zeros(2, 64))
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out, linear.bias.detach().expand(2, -1))


def test_quantize_int8_replaces_every_linear_in_a_copy():
    torch.manual_seed(1)
    model = torch.nn.Sequential(torch.nn.Linear(8, 16), torch.nn.GELU(), torch.nn.Sequential(torch.nn.Linear(16, 4)))
    q = quantize_int8(model)
    assert isinstance(q[0], Int8Linear) and isinstance(q[2][0], Int8Linear)
    assert isinstance(model[0], torch.nn.Linear)  # the float model is left as it was
    x = torch.randn(5, 8)
    with torch.no_grad():
        torch.testing.assert_close(q(x), model(x), atol=0.05, rtol=0.05)


def test_exact_under_the_avx2_kernels_the_stages_pin():
    """Without VNNI, oneDNN adds u8 x s8 product pairs in int16: full-range int8 weights saturated there."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import pipeline.orchestration, torch\n"  # first, as in a stage: it pins the AVX2 code paths
        "from pipeline.critics.quantization import Int8Linear\n"
        "layer = torch.nn.Linear(384, 8)\n"
        "torch.nn.init.constant_(layer.weight, 0.5)\n"  # every weight at its channel's maximum
        "x = torch.ones(4, 384)\n"
        "with torch.no_grad():\n"
        "    ref = layer(x)\n"
        "print(float((Int8Linear(layer)(x) - ref).abs().max() / ref.abs().max()))\n"
    )
    pins = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_CBWR")
    env = {k: v for k, v in os.environ.items() if k not in pins}
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env=env, capture_output=True, text=True, check=True)
    assert float(out.stdout.strip()) < 1e-3
