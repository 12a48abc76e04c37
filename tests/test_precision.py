"""sb3_cem/precision.py: torch's floating-point settings for a block of code, restored after it."""

import pytest
import torch as th

from sb3_cem.precision import denormals_flushed, flush_denormals

CPU_CAN_FLUSH = th.set_flush_denormal(False)  # False: this CPU has no flush-to-zero flags (and nothing changed)
needs_flush_support = pytest.mark.skipif(not CPU_CAN_FLUSH, reason="this CPU cannot flush subnormals")
TINY_NORMAL = th.finfo(th.float32).tiny


@needs_flush_support
def test_flush_denormals_is_in_effect_inside_the_block_only_and_restored_on_error():
    assert not denormals_flushed()
    with flush_denormals(True):
        assert denormals_flushed()
        assert th.full((1,), TINY_NORMAL / 4).mul(1.0).item() == 0.0
    assert not denormals_flushed()
    assert th.full((1,), TINY_NORMAL / 4).mul(1.0).item() > 0.0
    with pytest.raises(RuntimeError, match="inside"):
        with flush_denormals(True):
            raise RuntimeError("inside")
    assert not denormals_flushed()


@needs_flush_support
def test_flush_denormals_false_or_nested_leaves_the_setting_as_it_was():
    with flush_denormals(False):
        assert not denormals_flushed()
    th.set_flush_denormal(True)
    try:
        with flush_denormals(False):
            assert denormals_flushed()
        with flush_denormals(True):
            assert denormals_flushed()
        assert denormals_flushed()  # the outer setting is not switched off by the inner block
    finally:
        th.set_flush_denormal(False)


def adam_first_moment_of_a_weight_whose_gradient_died(steps: int) -> th.Tensor:
    """
    :param steps: Adam steps, the first with gradient 1, the others with gradient 0 (a dead ReLU's weight)
    :return: Adam's first moment after them (0.1 * 0.9 ** (steps - 1) in exact arithmetic)
    """
    weight = th.zeros(8, requires_grad=True)
    optimizer = th.optim.Adam([weight], lr=1e-3, fused=True)
    for step in range(steps):
        weight.grad = th.full_like(weight, 1.0 if step == 0 else 0.0)
        optimizer.step()
    return optimizer.state[weight]["exp_avg"]


@needs_flush_support
def test_flushing_turns_the_subnormal_adam_moments_of_dead_weights_into_zeros():
    # 0.1 * 0.9 ** 850 is about 1e-40: below the smallest normal float32 (1.2e-38), the CPU's slow path.
    steps = 851
    moment = adam_first_moment_of_a_weight_whose_gradient_died(steps)
    assert th.all((moment > 0) & (moment < TINY_NORMAL))
    with flush_denormals(True):
        flushed = adam_first_moment_of_a_weight_whose_gradient_died(steps)
    assert th.all(flushed == 0)
    # Before the moments leave the normal range, flushing changes nothing.
    with flush_denormals(True):
        early = adam_first_moment_of_a_weight_whose_gradient_died(700)
    assert th.equal(early, adam_first_moment_of_a_weight_whose_gradient_died(700)) and th.all(early > TINY_NORMAL)
