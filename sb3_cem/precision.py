"""torch's float32 matmul precision, set for a block of code and restored after it."""

import contextlib
from collections.abc import Iterator

import torch as th

# torch.set_float32_matmul_precision's values; on CPU, "medium" lets oneDNN compute float32 matmuls in bf16.
MATMUL_PRECISIONS = ("highest", "high", "medium")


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
