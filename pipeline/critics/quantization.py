"""Int8 Linear layers whose output for a token depends on that token only: weights int8 per output channel,
activations quantised per token (row) at run time, products summed in int32 (`torch._int_mm`).

torch's dynamic quantisation (`torch.ao.quantization.quantize_dynamic`) picks one activation scale per
forward pass, from the largest value in the whole batch, so a candidate's score moved with whatever else was
scored beside it, and a score cache kept whichever value the first batch gave. Here a token's scale comes
from its own row and integer sums are exact in any order, so a Linear layer gives the same bits for a token
alone or in any batch (tests/critics/test_quantization.py checks it).
"""

from __future__ import annotations

import copy

import torch

QMAX = 127  # activations: symmetric int8, -127..127, so that negation is exact
# weights: 7 bits. Without VNNI (an AVX2 host, or the AVX2 kernels every stage pins) oneDNN adds pairs of
# u8 x s8 products in int16, which saturates unless |weight| <= 64 (tests/critics/test_quantization.py)
WEIGHT_QMAX = 63


def _row_scales(x: torch.Tensor, qmax: int = QMAX) -> torch.Tensor:
    """max |x| / qmax per row, 1 for an all-zero row (its int8 values are 0 whatever the scale)."""
    amax = x.abs().amax(dim=-1, keepdim=True)
    return torch.where(amax > 0, amax / qmax, torch.ones_like(amax))


def _quantize_rows(x: torch.Tensor, scales: torch.Tensor, qmax: int = QMAX) -> torch.Tensor:
    return torch.round(x / scales).clamp_(-qmax, qmax).to(torch.int8)


class Int8Linear(torch.nn.Module):
    """Inference-only int8 stand-in for a float `torch.nn.Linear` (CPU)."""

    def __init__(self, linear: torch.nn.Linear):
        super().__init__()
        weight = linear.weight.detach().float()
        scales = _row_scales(weight, WEIGHT_QMAX)  # [out, 1]: one scale per output channel
        self.in_features, self.out_features = linear.in_features, linear.out_features
        self.register_buffer("weight_int8", _quantize_rows(weight, scales, WEIGHT_QMAX), persistent=False)
        self.register_buffer("weight_scale", scales.reshape(-1), persistent=False)
        bias = linear.bias.detach().float() if linear.bias is not None else None
        self.register_buffer("bias", bias, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        rows = x.reshape(-1, self.in_features).float()
        scales = _row_scales(rows)
        acc = torch._int_mm(_quantize_rows(rows, scales), self.weight_int8.t())  # exact int32 sums
        out = acc.to(torch.float32).mul_(scales).mul_(self.weight_scale)
        if self.bias is not None:
            out.add_(self.bias)
        return out.reshape(*shape[:-1], self.out_features).to(x.dtype)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, int8 per-token"


def quantize_int8(model: torch.nn.Module) -> torch.nn.Module:
    """A copy of `model` with every `torch.nn.Linear` replaced by an `Int8Linear` (for inference)."""
    model = copy.deepcopy(model)
    _replace_linears(model)
    return model


def _replace_linears(module: torch.nn.Module) -> None:
    for name, child in list(module.named_children()):
        if isinstance(child, torch.nn.Linear):
            setattr(module, name, Int8Linear(child))
        else:
            _replace_linears(child)
