"""Floating-point settings of torch on the CPU, set for a block of code and restored after it."""

import contextlib
from collections.abc import Iterator

import torch as th

# torch.set_float32_matmul_precision's values; on CPU, "medium" lets oneDNN compute float32 matmuls in bf16.
MATMUL_PRECISIONS = ("highest", "high", "medium")
# The largest float32 subnormal is just below this (torch.finfo(torch.float32).tiny, the smallest normal).
_SUBNORMAL_PROBE = th.finfo(th.float32).tiny / 2


@contextlib.contextmanager
def float32_matmul_precision(precision: str) -> Iterator[None]:
    """
    :param precision: one of ``MATMUL_PRECISIONS``, in effect inside the block; the previous value is restored
        after it, also when it raises
    """
    previous = th.get_float32_matmul_precision()
    th.set_float32_matmul_precision(precision)
    try:
        yield
    finally:
        th.set_float32_matmul_precision(previous)


def denormals_flushed() -> bool:
    """
    :return: whether the calling thread's CPU flushes subnormal floats to zero (torch has no getter for
        ``torch.set_flush_denormal``, so this multiplies a subnormal and looks at the result)
    """
    return bool((th.full((1,), _SUBNORMAL_PROBE) * 1.0).item() == 0.0)


@contextlib.contextmanager
def flush_denormals(enabled: bool) -> Iterator[None]:
    """
    ``torch.set_flush_denormal(True)`` inside the block when ``enabled`` (the previous mode is restored after
    it, also when it raises); nothing when not, or on a CPU without the flush-to-zero flags.

    The flags (FTZ/DAZ in x86's MXCSR) belong to a thread: only work done on the calling thread is affected,
    so with more than one torch thread the other threads' share of an op still computes with subnormals.

    :param enabled: whether to flush subnormals to zero inside the block
    """
    previous = denormals_flushed()
    if not enabled or previous or not th.set_flush_denormal(True):
        yield
        return
    try:
        yield
    finally:
        th.set_flush_denormal(previous)
