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

    Create one per phase of updates: it holds the optimizer's state tensors, which ``load_state_dict``
    replaces. Learning-rate changes between calls are seen (the group's values are read at every call).

    :param optimizer: the optimizer to step
    """

    def __init__(self, optimizer: Optimizer):
        self.optimizer = optimizer
        self.direct = supports_direct_step(optimizer)
        self._params = list(optimizer.param_groups[0]["params"]) if self.direct else []
        self._state: tuple[list[th.Tensor], list[th.Tensor], list[th.Tensor]] | None = None

    def __call__(self) -> None:
        grads = [parameter.grad for parameter in self._params]
        if not self.direct or any(grad is None for grad in grads):
            self.optimizer.step()
            return
        if self._state is None:
            self.optimizer.step()  # creates exp_avg, exp_avg_sq and step; taken by reference below
            states = [self.optimizer.state[parameter] for parameter in self._params]
            self._state = tuple([state[key] for state in states] for key in ("exp_avg", "exp_avg_sq", "step"))
            return
        group = self.optimizer.param_groups[0]
        exp_avgs, exp_avg_sqs, steps = self._state
        decoupled = group.get("decoupled_weight_decay", type(self.optimizer) is th.optim.AdamW)
        kernel = th._fused_adamw_ if decoupled else th._fused_adam_
        with th.no_grad():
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
