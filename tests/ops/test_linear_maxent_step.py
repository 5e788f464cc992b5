"""``ops.linear_maxent_step``, MaxEnt's step in one compiled call, at the op's edge: the
shapes it refuses, where it declines, and that a declined step writes nothing. (Its
results against the reference step: tests/trainers/test_fused.py.)"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import to_tabular
from oracles import random_dense_mdp

from torch_irl import TabularMDP, ops

pytestmark = pytest.mark.skipif(
    not ops.compiled.available(), reason="the compiled backend needs Numba"
)

S, F = 12, 4


def arguments(seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    mdp = to_tabular(random_dense_mdp(rng, S, 3, gamma=0.9, branching=3, n_terminal=1))
    z = torch.zeros
    return {
        "mdp": mdp,
        "features": torch.tensor(rng.normal(size=(S, F))),
        "params": (torch.tensor(rng.normal(size=F)), None),
        "grads": (z(F, dtype=torch.float64), None),
        "moments": (z(F, dtype=torch.float64), z(F, dtype=torch.float64), None, None),
        "expert": torch.full((S,), 0.5, dtype=torch.float64),
        "solution": (z(S, dtype=torch.float64), z(S, dtype=torch.float64)),
        "planner": (1.0, 1e-10, 100, 100, 3),
        "objective": (6.0, 0.0, 0.0, 0.0),
        "adam": (0.1, 0.999, 0.001, 0.05 / 0.1, (1 - 0.999) ** 0.5, 1e-8, 0.0),
    }


def finite_arguments(seed: int = 0) -> dict:
    """``arguments`` on a finite horizon of 6 steps: no warm start."""
    args = arguments(seed)
    return dict(args, mdp=args["mdp"].replace(horizon=6), solution=None)


def written(args: dict) -> list[torch.Tensor]:
    return [args["params"][0], args["grads"][0], *args["moments"][:2], *(args["solution"] or ())]


@pytest.mark.parametrize("horizon", ["discounted", "finite"])
def test_a_step_writes_the_parameters_moments_and_solution(horizon):
    args = arguments() if horizon == "discounted" else finite_arguments()
    args["grads"][0].fill_(float("nan"))
    before = [t.clone() for t in written(args)]
    taken = ops.linear_maxent_step(**args)
    assert taken is not None
    assert taken.n_iters >= 1 if horizon == "discounted" else taken.n_iters == 6
    assert all(not torch.equal(a, b) for a, b in zip(before, written(args), strict=True))
    assert bool(torch.isfinite(args["grads"][0]).all())


@pytest.mark.parametrize(
    ("name", "change"),
    [
        ("features", lambda a: {"features": a["features"][:-1]}),
        ("weight", lambda a: {"params": (a["params"][0][:-1], None)}),
        ("expert", lambda a: {"expert": a["expert"][:-1]}),
        ("exp_avg", lambda a: {"moments": (a["moments"][0][:-1], *a["moments"][1:])}),
        ("values", lambda a: {"solution": (a["solution"][0][:-1], a["solution"][1])}),
        ("gradient", lambda a: {"grads": (a["grads"][0][:-1], None)}),
    ],
)
def test_shapes_that_do_not_fit_are_refused_by_name(name, change):
    args = arguments()
    args.update(change(args))
    with pytest.raises(ValueError, match=f"^{name} must have shape"):
        ops.linear_maxent_step(**args)


def test_a_warm_start_is_given_to_a_discounted_mdp_only():
    with pytest.raises(ValueError, match=r"^solution is missing"):
        ops.linear_maxent_step(**dict(arguments(), solution=None))
    args = finite_arguments()
    with pytest.raises(ValueError, match=r"^a finite horizon has no warm start"):
        ops.linear_maxent_step(**dict(args, solution=arguments()["solution"]))


def test_a_finite_table_too_large_for_one_thread_is_declined():
    """From 2¹⁵ entries S·A·K on, the reference step runs (with the parallel kernels)."""
    rng = np.random.default_rng(0)
    below = 2**15 // 9  # (states of 3 actions × 3 successors: the largest table below 2¹⁵)
    for states, takes in ((below, True), (below + 1, False)):
        mdp = TabularMDP(
            torch.tensor(rng.integers(states, size=(states, 3, 3))),
            torch.full((states, 3, 3), 1 / 3, dtype=torch.float64),
            torch.full((states,), 1 / states, dtype=torch.float64),
            discount=0.9,
            horizon=2,
        )
        args = dict(
            finite_arguments(),
            mdp=mdp,
            features=torch.tensor(rng.normal(size=(states, F))),
            expert=torch.full((states,), 2 / states, dtype=torch.float64),
        )
        assert (ops.linear_maxent_step(**args) is not None) == takes


def test_a_bias_without_its_moments_is_refused():
    args = arguments()
    args["params"] = (args["params"][0], torch.zeros((), dtype=torch.float64))
    with pytest.raises(ValueError, match="bias"):
        ops.linear_maxent_step(**args)


def declined(kind: str) -> dict:
    args = arguments()
    if kind == "non-finite reward":
        args["params"][0][1] = float("inf")
    elif kind == "unconverged solve":
        args["planner"] = (1.0, 1e-10, 1, 100, 3)  # one backup: not converged
    elif kind == "non-contiguous moment":
        m = torch.zeros(F, 2, dtype=torch.float64)[:, 0]
        args["moments"] = (m, *args["moments"][1:])
    elif kind == "non-finite gradient":
        args["objective"] = (1e-310, 0.0, 0.0, 0.0)  # (the gradient divided by the scale)
    elif kind == "non-finite parameter":
        args["adam"] = (0.1, 0.999, 0.001, 1e308, 1e3, 1e-8, 0.0)  # (a step of 1e308)
    elif kind == "reference backend":
        pass
    elif kind == "state-action features":
        args["features"] = args["features"][:, None, :].expand(S, 3, F).contiguous()
    elif kind == "finite horizon, non-finite reward":
        args = finite_arguments()
        args["params"][0][1] = float("inf")
    elif kind == "finite horizon, float32":
        args = declined("float32")
        args.update(mdp=args["mdp"].replace(horizon=5), solution=None)
    elif kind == "float32":
        args = {
            k: (
                v.to(dtype=torch.float32)
                if k == "mdp"
                else tuple(t.float() if t is not None else None for t in v)
                if isinstance(v, tuple) and k not in ("planner", "objective", "adam")
                else v.float()
                if isinstance(v, torch.Tensor)
                else v
            )
            for k, v in args.items()
        }
    return args


@pytest.mark.parametrize(
    "kind",
    [
        "non-finite reward",
        "non-finite gradient",
        "non-finite parameter",
        "unconverged solve",
        "non-contiguous moment",
        "reference backend",
        "state-action features",
        "finite horizon, non-finite reward",
        "finite horizon, float32",
        "float32",
    ],
)
def test_a_declined_step_writes_nothing(kind):
    args = declined(kind)
    before = [t.clone() for t in written(args)]
    with ops.backend("reference" if kind == "reference backend" else "compiled"):
        assert ops.linear_maxent_step(**args) is None
    assert all(torch.equal(a, b) for a, b in zip(before, written(args), strict=True))


def bound(args: dict) -> dict:
    """The arguments of ``ops.linear_maxent_call``: those of the step without its numbers
    and gradients."""
    drop = ("grads", "planner", "objective", "adam")
    return {k: v for k, v in args.items() if k not in drop}


@pytest.mark.parametrize("horizon", ["discounted", "finite"])
def test_a_bound_call_takes_the_steps_of_the_one_shot_op(horizon):
    make = arguments if horizon == "discounted" else finite_arguments
    one_shot, steps = make(), make()
    call = ops.linear_maxent_call(**bound(steps))
    assert call is not None
    for _ in range(5):
        numbers = {k: one_shot[k] for k in ("planner", "objective", "adam")}
        a = ops.linear_maxent_step(**one_shot)
        b = call(steps["grads"], **numbers)
        assert a == b  # (the same reports, to the last bit)
    assert all(torch.equal(x, y) for x, y in zip(written(one_shot), written(steps), strict=True))


def test_a_cached_call_is_kept_while_its_tensors_stay_and_rebuilt_when_one_moves():
    args = arguments()
    call = ops.linear_maxent_call(**bound(args))
    assert ops.linear_maxent_call(**bound(args), cached=call) is call
    args["params"][0].add_(1.0)  # (new values in place: the same call reads them)
    assert ops.linear_maxent_call(**bound(args), cached=call) is call
    moved = dict(args, solution=(args["solution"][0].clone(), args["solution"][1]))
    other = ops.linear_maxent_call(**bound(moved), cached=call)
    assert other is not None and other is not call
    assert not other.serves(**bound(args)) and other.serves(**bound(moved))
    with ops.backend("reference"):
        assert ops.linear_maxent_call(**bound(args), cached=call) is None
    shrunk = dict(args, params=(args["params"][0][:-1], None))
    with pytest.raises(ValueError, match=r"^weight must have shape"):
        ops.linear_maxent_call(**bound(shrunk), cached=call)


@pytest.mark.parametrize(
    "grads",
    [
        (torch.zeros(F - 1, dtype=torch.float64), None),
        (torch.zeros(F, dtype=torch.float32), None),
        (torch.zeros(F, 2, dtype=torch.float64)[:, 0], None),
        (torch.zeros(F, dtype=torch.float64), torch.zeros((), dtype=torch.float64)),
    ],
    ids=["shape", "dtype", "strided", "a bias's gradient without a bias"],
)
def test_a_bound_call_refuses_gradients_that_do_not_fit(grads):
    args = arguments()
    call = ops.linear_maxent_call(**bound(args))
    before = [t.clone() for t in written(args)]
    with pytest.raises(ValueError, match=r"gradient(: the reward has no bias| must be a contig)"):
        call(grads, args["planner"], args["objective"], args["adam"])
    assert all(torch.equal(a, b) for a, b in zip(before, written(args), strict=True))
