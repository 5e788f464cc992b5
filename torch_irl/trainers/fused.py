"""MaxEnt's training step in one compiled call, where it applies: a linear state reward,
Adam, and a small discounted MDP that the soft planner solves by Newton's method, or a
small finite-horizon one (``torch_irl.ops.linear_maxent_step``).

The reference step (``MaxEntIRL``'s closure under ``torch.optim.Adam.step``) goes through
the planner's autograd Function, autograd and the optimiser: some forty torch calls of a
few microseconds each, so that on a 25-state gridworld the step's own work, not the
planning, sets the pace (docs/performance.md, small problems). :func:`linear_step` reads
what the reference step reads (the parameters, Adam's hyper-parameters and moments, the
planner's warm start), has the compiled op take the step, and leaves what the reference
leaves: the parameters and moments (in place), their gradients, Adam's step count and the
planner's record of solutions, so that a checkpoint, a resume, or a switch from one to the
other, is the same to rounding. Where the trainer differs from that setting (another model,
optimiser, option or planner, a frozen parameter, a hook or an LR scheduler that would see
the reference step), on Adam's first step (which creates its state), or where the step
meets what the reference warns or raises about, it returns None and the reference step
runs (docs/algorithms/maxent.md#the-compiled-step lists the conditions).
"""

from __future__ import annotations

import numbers
import weakref
from collections.abc import Sequence
from typing import Any, Protocol

import torch
from torch import nn
from torch.nn.modules import module as modules
from torch.optim import optimizer as optimizers

from torch_irl import ops
from torch_irl.mdp import TabularMDP
from torch_irl.ops import LinearMaxEntCall, LinearMaxEntStep
from torch_irl.planning.bellman import default_tol
from torch_irl.planning.newton import NEWTON_MAX_STEPS, NEWTON_PATIENCE
from torch_irl.planning.soft import SoftValueIteration, choose_solver
from torch_irl.rewards import LinearReward

__all__ = ["Trainer", "adam_hyper", "linear_step"]

#: Each trainer's compiled call (``ops.linear_maxent_call``), kept while it serves the
#: trainer's tensors, so that a step pays for its checks and views only when they change.
_CALLS: weakref.WeakKeyDictionary[Any, LinearMaxEntCall] = weakref.WeakKeyDictionary()


class Trainer(Protocol):
    """What :func:`linear_step` reads and writes of a ``MaxEntIRL`` trainer."""

    mdp: TabularMDP
    features: torch.Tensor
    model: nn.Module
    optimizer: torch.optim.Optimizer
    planner: Any
    config: Any
    expert: Any


#: Adam's options that the compiled step does not take (each must be off).
_ADAM_OFF = ("amsgrad", "maximize", "capturable", "differentiable", "fused", "foreach")


def _real(x: Any) -> bool:
    # (float and int first: the ABC check of numbers.Real costs microseconds)
    return (
        type(x) is float
        or type(x) is int
        or (isinstance(x, numbers.Real) and not isinstance(x, bool))
    )


def _hooked(model: nn.Module, optimizer: torch.optim.Optimizer, params: list[Any]) -> bool:
    """Whether a hook would see the reference step that the compiled one leaves out: the
    model's forward or backward hooks (its own or global ones), the parameters' gradient
    hooks, the optimiser's step hooks (its own or global ones), or a ``step`` replaced on
    the optimiser itself (as an LR scheduler wraps it). (Where torch 2.13 keeps them.)"""
    return bool(
        model._forward_hooks
        or model._forward_pre_hooks
        or model._backward_hooks
        or model._backward_pre_hooks
        or modules._global_forward_hooks
        or modules._global_forward_pre_hooks
        or modules._global_backward_hooks
        or modules._global_backward_pre_hooks
        or optimizer._optimizer_step_pre_hooks
        or optimizer._optimizer_step_post_hooks
        or optimizers._global_optimizer_pre_hooks
        or optimizers._global_optimizer_post_hooks
        or "step" in vars(optimizer)
        or any(p._backward_hooks or p._post_accumulate_grad_hooks for p in params)
    )


def adam_hyper(
    optimizer: torch.optim.Optimizer, params: Sequence[torch.Tensor]
) -> tuple[float, float, float, float, float, float, float] | None:
    """The numbers of the next ``torch.optim.Adam`` step on ``params`` as the compiled step
    takes them, (1 − β1, β2, 1 − β2, lr/(1 − β1ᵗ), √(1 − β2ᵗ), eps, weight decay) for the
    step t being taken, computed as ``torch.optim.adam``'s single-tensor step computes them;
    None where that is not the step ``optimizer.step()`` would take: another optimiser,
    several parameter groups or other parameters, an option in ``_ADAM_OFF`` or decoupled
    weight decay on, a tensor hyper-parameter, or no state yet (the first step)."""
    if type(optimizer) is not torch.optim.Adam or len(optimizer.param_groups) != 1:
        return None
    group = optimizer.param_groups[0]
    if any(map(group.get, _ADAM_OFF)) or group.get("decoupled_weight_decay"):
        return None
    if len(group["params"]) != len(params) or any(
        a is not b for a, b in zip(group["params"], params, strict=True)
    ):
        return None
    lr, (beta1, beta2) = group["lr"], group["betas"]
    eps, decay = group["eps"], group["weight_decay"]
    if not all(_real(x) for x in (lr, beta1, beta2, eps, decay)):
        return None
    steps = set()
    for p in params:
        state = optimizer.state.get(p)
        if not state or not {"step", "exp_avg", "exp_avg_sq"} <= set(state):
            return None
        steps.add(float(state["step"]))
    if len(steps) != 1:
        return None
    t = steps.pop() + 1
    return (
        1 - beta1,
        beta2,
        1 - beta2,
        lr / (1 - beta1**t),
        (1 - beta2**t) ** 0.5,
        eps,
        decay,
    )


def _kept(trainer: Trainer) -> LinearMaxEntCall | None:
    """The call kept for ``trainer`` (None for one that cannot be weakly referenced)."""
    try:
        return _CALLS.get(trainer)
    except TypeError:
        return None


def _keep(trainer: Trainer, call: LinearMaxEntCall | None) -> None:
    """Keep ``call`` for ``trainer``'s next step, or drop the kept one (None), so that no
    tensor is held for a step that runs the reference. (Nothing is kept for a trainer
    that cannot be weakly referenced: its calls are built every step.)"""
    try:
        if call is None:
            _CALLS.pop(trainer, None)
        else:
            _CALLS[trainer] = call
    except TypeError:
        pass


def linear_step(trainer: Trainer, scale: float) -> LinearMaxEntStep | None:
    """Take ``trainer``'s next step in one compiled call, with the gradient divided by
    ``scale`` (the expected decisions per trajectory), and leave its state as the reference
    step would; None (nothing changed) where the reference step must run."""
    planner, model, config = trainer.planner, trainer.model, trainer.config
    mdp = trainer.mdp
    if (
        type(model) is not LinearReward
        or trainer.features.ndim != 2
        or not isinstance(planner, SoftValueIteration)
        or planner.gradient != "implicit"
        or (mdp.horizon is None and choose_solver(mdp, planner.solver) != "newton")
    ):
        return None
    params = [model.weight] if model.bias is None else [model.weight, model.bias]
    if not all(p.requires_grad for p in params) or _hooked(model, trainer.optimizer, params):
        return None
    adam = adam_hyper(trainer.optimizer, params)
    if adam is None:
        return None
    states = [trainer.optimizer.state[p] for p in params]
    solution = None  # (a finite horizon plans by backward induction, from no warm start)
    if mdp.horizon is None:
        solution = planner.solution_in_place()
        if solution is None:
            return None
    moments = (
        states[0]["exp_avg"],
        states[0]["exp_avg_sq"],
        states[1]["exp_avg"] if len(states) == 2 else None,
        states[1]["exp_avg_sq"] if len(states) == 2 else None,
    )
    weight, bias = params[0], params[1] if len(params) == 2 else None
    call = ops.linear_maxent_call(
        mdp,
        trainer.features,
        (weight, bias),
        moments,
        trainer.expert.visitation,
        solution,
        cached=_kept(trainer),
    )
    _keep(trainer, call)
    if call is None:
        return None
    # New gradient tensors, as autograd makes after zero_grad(): one held from an earlier
    # step keeps its values.
    grads = [torch.empty_like(p) for p in params]
    tol = default_tol(mdp.dtype) if planner.tol is None else planner.tol
    taken = call(
        (grads[0], grads[1] if len(grads) == 2 else None),
        (planner.temperature, tol, planner.max_iters, NEWTON_MAX_STEPS, NEWTON_PATIENCE),
        (scale, config.l1, config.l2, config.grad_clip or 0.0),
        adam,
    )
    if taken is None:
        return None
    for p, g, state in zip(params, grads, states, strict=True):
        p.grad = g
        # Adam's ``step += 1`` on its float32 count (exact: t + 1 is exact in float64 and
        # rounds to float32 as the float32 sum does), at a third of the in-place add's cost.
        state["step"].fill_(float(state["step"]) + 1)
    planner.recorded_in_place(adjoint_iters=None if mdp.horizon is not None else 1)
    return taken
