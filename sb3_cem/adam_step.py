"""
A fused Adam step without ``Optimizer.step``'s per-call Python work, for the batched gradient phase.

``torch.optim.Adam(fused=True).step()`` ends in two kernels: ``torch._foreach_add_`` on the step counts and
``torch._fused_adam_`` (``_fused_adamw_`` for decoupled weight decay) on all parameters at once. Before them it
runs hooks, profiler annotations, per-parameter state lookups and a regrouping of the tensors by device and
dtype, every call. With the small networks of CEM-RL that wrapper is a measurable share of an update: calling
the two kernels directly took the batched bf16 critic update from 3.54 to 3.20 ms and the 5 actors' update from
5.66 to 5.44 ms (ad-hoc A/B, medians of 30 interleaved blocks, QuadrupedFlat-v0, 400-300, one thread; issue 6
notes), with bitwise the same parameters and Adam state.
"""

import torch as th
from torch.optim import Optimizer


def supports_direct_step(optimizer: Optimizer) -> bool:
    """
    :param optimizer: an optimizer
    :return: whether :class:`FusedAdamStep` can call its kernels directly: exactly ``torch.optim.Adam`` or
        ``AdamW`` with ``fused=True``, one parameter group, float hyperparameters, no amsgrad, maximize,
        capturable or differentiable mode and no step hooks (the direct call would skip them)
    """
    if type(optimizer) not in (th.optim.Adam, th.optim.AdamW) or len(optimizer.param_groups) != 1:
        return False
    group = optimizer.param_groups[0]
    if not group.get("fused") or any(group.get(flag) for flag in ("amsgrad", "maximize", "capturable", "differentiable")):
        return False
    if isinstance(group["lr"], th.Tensor) or any(isinstance(beta, th.Tensor) for beta in group["betas"]):
        return False
    return not (optimizer._optimizer_step_pre_hooks or optimizer._optimizer_step_post_hooks or has_global_step_hooks())


def has_global_step_hooks() -> bool:
    """
    :return: whether hooks registered with ``torch.optim.optimizer.register_optimizer_step_{pre,post}_hook``
        exist (True when this torch keeps them somewhere else, so that they are never skipped)
    """
    from torch.optim import optimizer as optimizer_module

    registries = [
        getattr(optimizer_module, name, None) for name in ("_global_optimizer_pre_hooks", "_global_optimizer_post_hooks")
    ]
    return any(registry is None or len(registry) > 0 for registry in registries)


class FusedAdamStep:
    """
    ``optimizer.step()`` for a fused Adam or AdamW, calling its kernels directly after one regular step (which
    creates the Adam state); any optimizer or setting that :func:`supports_direct_step` rejects, and any step
    where a parameter has no gradient, goes through ``optimizer.step()``.

    Create one per phase of updates, as a context manager: it holds the optimizer's state tensors, which
    ``load_state_dict`` replaces. Learning-rate changes between calls are seen (the group's values are read at
    every call). When every parameter's step count is the same (always, unless some parameters once had no
    gradient), only the first parameter's count is incremented and handed to the kernel for all of them: on a CPU
    ``torch._foreach_add_`` is one ``add_`` per tensor, ~5-10 us each inside the updates (ad hoc profile: 12 of
    them per critic update, ~2.5% of it). The other counts are brought up to date when the context is left and
    before any step that goes through ``optimizer.step()``.

    :param optimizer: the optimizer to step
    """

    def __init__(self, optimizer: Optimizer):
        self.optimizer = optimizer
        self.direct = supports_direct_step(optimizer)
        self._params = list(optimizer.param_groups[0]["params"]) if self.direct else []
        self._state: tuple[list[th.Tensor], list[th.Tensor], list[th.Tensor]] | None = None
        self._shared_step: list[th.Tensor] | None = None  # the first count, once per parameter
        self._counts_behind = False  # whether the counts but the first lag behind it

    def __enter__(self) -> "FusedAdamStep":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.sync_step_counts()

    def sync_step_counts(self) -> None:
        """Copy the first parameter's step count into the others' (a no-op when they are up to date)."""
        if self._counts_behind and self._state is not None:
            steps = self._state[2]
            with th.no_grad():
                th._foreach_copy_(steps[1:], [steps[0]] * (len(steps) - 1))
            self._counts_behind = False

    def __call__(self) -> None:
        grads = [parameter.grad for parameter in self._params]
        if not self.direct or any(grad is None for grad in grads):
            self.sync_step_counts()
            self.optimizer.step()
            self._shared_step = self._shared_step_if_equal()
            return
        if self._state is None:
            self.optimizer.step()  # creates exp_avg, exp_avg_sq and step; taken by reference below
            states = [self.optimizer.state[parameter] for parameter in self._params]
            self._state = tuple([state[key] for state in states] for key in ("exp_avg", "exp_avg_sq", "step"))
            self._shared_step = self._shared_step_if_equal()
            return
        group = self.optimizer.param_groups[0]
        exp_avgs, exp_avg_sqs, steps = self._state
        decoupled = group.get("decoupled_weight_decay", type(self.optimizer) is th.optim.AdamW)
        kernel = th._fused_adamw_ if decoupled else th._fused_adam_
        with th.no_grad():
            if self._shared_step is not None:
                steps[0].add_(1)
                steps = self._shared_step
                self._counts_behind = len(steps) > 1
            else:
                th._foreach_add_(steps, 1)
            kernel(
                self._params,
                grads,
                exp_avgs,
                exp_avg_sqs,
                [],
                steps,
                amsgrad=False,
                lr=group["lr"],
                beta1=group["betas"][0],
                beta2=group["betas"][1],
                weight_decay=group["weight_decay"],
                eps=group["eps"],
                maximize=False,
            )

    def _shared_step_if_equal(self) -> list[th.Tensor] | None:
        """
        :return: the first parameter's step count repeated once per parameter, when all counts are equal (else
            None: each parameter's own count is used)
        """
        if self._state is None:
            return None
        steps = self._state[2]
        if any(not th.equal(step, steps[0]) for step in steps[1:]):
            return None
        return [steps[0]] * len(steps)
