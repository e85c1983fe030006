"""Training that gives the same bytes twice: a fixed intra-op thread count and deterministic kernels."""

from __future__ import annotations

from contextlib import contextmanager

import torch

# CPU kernels split their sums by thread count, so a checkpoint's bytes depend on it (docs/reproducibility.md).
TRAIN_THREADS = 2


@contextmanager
def reproducible_torch(threads: int | None = None):
    """Fixed intra-op thread count (default TRAIN_THREADS) and deterministic kernels for the duration; restores
    both after. Used by the planner's and the critics' training."""
    threads = threads or TRAIN_THREADS
    before = (
        torch.get_num_threads(),
        torch.are_deterministic_algorithms_enabled(),
        torch.is_deterministic_algorithms_warn_only_enabled(),
    )
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True, warn_only=True)  # warn, not fail, where an op has no such kernel
    try:
        yield
    finally:
        torch.set_num_threads(before[0])
        torch.use_deterministic_algorithms(before[1], warn_only=before[2])
