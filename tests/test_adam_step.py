import copy

import pytest
import torch as th
from torch.optim.optimizer import register_optimizer_step_pre_hook

from sb3_cem.adam_step import FusedAdamStep, supports_direct_step


def make_params(seed: int = 0) -> list[th.nn.Parameter]:
    generator = th.Generator().manual_seed(seed)
    return [th.nn.Parameter(th.randn(shape, generator=generator)) for shape in ((40, 30), (40,), (1, 40), (1,))]


def train(params: list[th.nn.Parameter], optimizer: th.optim.Optimizer, step, n_steps: int, seed: int = 1) -> None:
    generator = th.Generator().manual_seed(seed)
    for update in range(n_steps):
        x = th.randn(16, 30, generator=generator)
        loss = ((th.relu(x @ params[0].T + params[1]) @ params[2].T + params[3]) ** 2).mean()
        optimizer.zero_grad(set_to_none=update % 2 == 0)  # fresh gradient tensors and reused ones
        loss.backward()
        step()
        if update == n_steps // 2:
            optimizer.param_groups[0]["lr"] *= 0.5  # a learning-rate schedule between steps


@pytest.mark.parametrize(
    "optimizer_class, kwargs",
    [(th.optim.Adam, {}), (th.optim.Adam, {"weight_decay": 0.1}), (th.optim.AdamW, {"weight_decay": 0.1})],
)
def test_direct_steps_are_bitwise_those_of_optimizer_step(optimizer_class, kwargs):
    reference_params, direct_params = make_params(), make_params()
    reference = optimizer_class(reference_params, lr=1e-2, fused=True, **kwargs)
    direct = optimizer_class(direct_params, lr=1e-2, fused=True, **kwargs)
    train(reference_params, reference, reference.step, 25)
    with FusedAdamStep(direct) as stepper:
        assert stepper.direct
        train(direct_params, direct, stepper, 25)
    for mine, theirs in zip(direct_params, reference_params, strict=True):
        assert th.equal(mine, theirs)
        for key in ("exp_avg", "exp_avg_sq", "step"):
            assert th.equal(direct.state[mine][key], reference.state[theirs][key])


def test_direct_steps_skip_optimizer_step_after_the_first(monkeypatch):
    params = make_params()
    optimizer = th.optim.Adam(params, lr=1e-2, fused=True)
    calls = []
    original = th.optim.Adam.step
    monkeypatch.setattr(th.optim.Adam, "step", lambda self, *a, **k: calls.append(1) or original(self, *a, **k))
    foreach_adds = []
    original_add = th._foreach_add_
    monkeypatch.setattr(th, "_foreach_add_", lambda *a, **k: foreach_adds.append(1) or original_add(*a, **k))
    with FusedAdamStep(optimizer) as stepper:
        train(params, optimizer, stepper, 5)
        assert [int(optimizer.state[param]["step"]) for param in params] == [5, 1, 1, 1]  # one count stepped
    assert len(calls) == 1  # only the one that creates the Adam state
    # The first parameter's count stands for all (one add_ per step, not one per tensor), the others follow it on exit.
    assert [int(optimizer.state[param]["step"]) for param in params] == [5, 5, 5, 5]
    monkeypatch.undo()
    assert len(foreach_adds) == 1  # the regular first step's


def test_unequal_step_counts_are_stepped_each_and_a_fallback_brings_them_up_to_date_first():
    params, reference_params = make_params(), make_params()
    optimizer, reference = (th.optim.Adam(p, lr=1e-2, fused=True) for p in (params, reference_params))
    stepper = FusedAdamStep(optimizer)
    for tensors, step in ((params, stepper), (reference_params, reference.step)):
        for update in range(6):
            for tensor in tensors:
                tensor.grad = None
            # Direct steps (shared count), then a step with tensors 2 and 3 without gradient (fallback), then
            # direct steps with unequal counts.
            loss = sum(tensor.sum() ** 2 for tensor in (tensors if update != 2 else tensors[:2]))
            loss.backward()
            step()
    stepper.sync_step_counts()
    assert [int(optimizer.state[param]["step"]) for param in params] == [6, 6, 5, 5]
    for mine, theirs in zip(params, reference_params, strict=True):
        assert th.equal(mine, theirs)
        for key in ("exp_avg", "exp_avg_sq", "step"):
            assert th.equal(optimizer.state[mine][key], reference.state[theirs][key])


@pytest.mark.parametrize(
    "make_optimizer",
    [
        lambda params: th.optim.Adam(params, lr=1e-2),  # not fused
        lambda params: th.optim.Adam(params, lr=1e-2, fused=True, amsgrad=True),
        lambda params: th.optim.Adam([{"params": params[:2]}, {"params": params[2:]}], lr=1e-2, fused=True),
        lambda params: th.optim.SGD(params, lr=1e-2),
    ],
)
def test_other_optimizers_and_settings_go_through_optimizer_step(make_optimizer):
    reference_params, params = make_params(), make_params()
    reference, optimizer = make_optimizer(reference_params), make_optimizer(params)
    stepper = FusedAdamStep(optimizer)
    assert not stepper.direct
    train(reference_params, reference, reference.step, 6)
    train(params, optimizer, stepper, 6)
    for mine, theirs in zip(params, reference_params, strict=True):
        assert th.equal(mine, theirs)


def test_step_hooks_are_not_skipped():
    params = make_params()
    optimizer = th.optim.Adam(params, lr=1e-2, fused=True)
    seen = []
    optimizer.register_step_post_hook(lambda *args: seen.append(1))
    assert not supports_direct_step(optimizer)
    train(params, optimizer, FusedAdamStep(optimizer), 3)
    assert len(seen) == 3
    handle = register_optimizer_step_pre_hook(lambda *args: None)
    try:
        assert not supports_direct_step(th.optim.Adam(make_params(), fused=True))
    finally:
        handle.remove()
    assert supports_direct_step(th.optim.Adam(make_params(), fused=True))


def test_a_parameter_without_gradient_falls_back_for_that_step():
    params = make_params()
    reference_params = copy.deepcopy(params)
    optimizer = th.optim.Adam(params, lr=1e-2, fused=True)
    reference = th.optim.Adam(reference_params, lr=1e-2, fused=True)
    stepper = FusedAdamStep(optimizer)
    for tensors, step in ((params, stepper), (reference_params, reference.step)):
        for _ in range(3):
            loss = tensors[0].sum() ** 2 + tensors[1].sum() ** 2  # tensors 2 and 3 get no gradient
            for tensor in tensors:
                tensor.grad = None
            loss.backward()
            step()
    for mine, theirs in zip(params, reference_params, strict=True):
        assert th.equal(mine, theirs)
