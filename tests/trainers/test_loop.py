"""The shared training loop (torch_irl/trainers/loop.py): step budget, fit(0) and chunks,
history and logger calls, the stopping rule, and resume bit for bit through torch.save,
on a toy trainer whose state holds every kind a checkpoint stores (a tensor, a list of
tensors, plain data, a generator, a module and its optimiser); then MaxEnt's planners."""

from __future__ import annotations

import io
import math
import typing
from dataclasses import dataclass

import pytest
import torch

from torch_irl import (
    LinearReward,
    MaxEntConfig,
    MaxEntIRL,
    SoftValueIteration,
    rollout,
    soft_value_iteration,
    state_visitation,
)
from torch_irl.envs import gridworld, random_mdp
from torch_irl.trainers.loop import TrainingLoop
from torch_irl.trainers.maxent import PLANNERS, ExpertVisitation
from torch_irl.trainers.protocol import RewardResult


@dataclass(frozen=True)
class WalkConfig:
    max_steps: int = 10
    stop_above: float = math.inf


class Walk(TrainingLoop[RewardResult]):
    """A random walk that also fits a linear model to its positions by Adam: every step
    draws from the generator and moves the optimiser's state."""

    state = ("converged", "position", "generator", "_visited", "model", "optimizer", "_label")

    def __init__(self, config: WalkConfig, logger=None):
        super().__init__(logger=logger)
        self.mdp = random_mdp(3, 2, 2).mdp
        self.config = config
        self.position = torch.zeros(3, dtype=torch.float64)
        self.generator = torch.Generator().manual_seed(0)
        self._visited: list[torch.Tensor] = []
        self._label = {"name": "walk", "moves": 0}
        torch.manual_seed(0)
        self.model = torch.nn.Linear(3, 1).double()
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=0.1)

    def _step(self):
        if float(self.position.sum()) > self.config.stop_above:
            self.converged = True
            return {"walk/sum": float(self.position.sum())}
        self.position = self.position + torch.randn(
            3, generator=self.generator, dtype=torch.float64
        )
        self.optimizer.zero_grad()
        (self.model(self.position) ** 2).sum().backward()
        self.optimizer.step()
        self._visited.append(self.position.clone())
        self._label = {**self._label, "moves": self._label["moves"] + 1}
        self.step += 1
        return {"walk/sum": float(self.position.sum())}

    def result(self):
        return RewardResult(
            reward=self.position.clone(),
            policy=self.model.weight.detach().clone(),
            **self.outcome(),
        )


def test_budget_chunks_and_fit_zero():
    logged = []
    walk = Walk(WalkConfig(max_steps=7), logger=lambda step, m: logged.append((step, dict(m))))
    assert walk.total_steps == 7 and not walk.done
    nothing = walk.fit(0)
    assert nothing.n_steps == 0 and walk.history == [] and logged == []
    assert walk.fit(steps=3).n_steps == 3 and not walk.done
    assert walk.fit(steps=0).n_steps == 3  # fit(0): the current result, no step
    result = walk.fit()  # the rest of the budget, never beyond it
    assert result.n_steps == walk.step == 7 and walk.done and not result.converged
    assert walk.fit().n_steps == 7 and len(walk.history) == 7
    assert [s for s, _ in logged] == list(range(1, 8))
    assert [m for _, m in logged] == walk.history == result.history
    for metrics in walk.history:
        assert set(metrics) == {"walk/sum", "time/step_seconds"}
        assert metrics["time/step_seconds"] >= 0
    assert result.metrics == walk.history[-1]
    assert result.status == "step 7 of 7"
    with pytest.raises(ValueError, match="steps must be >= 0"):
        walk.fit(-1)
    with pytest.raises(TypeError, match="steps must be an integer or None, got float"):
        walk.fit(2.0)  # type: ignore[arg-type]


def test_a_stopping_rule_ends_the_loop_with_one_entry_more_than_steps():
    walk = Walk(WalkConfig(max_steps=100, stop_above=0.5))
    result = walk.fit()
    assert result.converged and walk.done and walk.step < 100
    assert len(walk.history) == walk.step + 1  # the entry of the check that stopped it
    assert float(walk._visited[-1].sum()) > 0.5
    assert walk.fit().n_steps == walk.step  # done: nothing more


def _through_torch_save(state):
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)


@pytest.mark.parametrize("stop_above", [math.inf, 1.0])
def test_resume_is_bit_for_bit_the_uninterrupted_run(stop_above):
    config = WalkConfig(max_steps=12, stop_above=stop_above)
    full = Walk(config)
    full.fit()
    first = Walk(config)
    first.fit(steps=4)
    state = _through_torch_save(first.state_dict())
    assert set(state) == {
        "step", "history", "converged", "position", "generator", "visited", "model",
        "optimizer", "label",
    }  # fmt: skip
    first.fit()  # training on after saving leaves the saved state alone
    assert state["step"] == 4 and len(state["visited"]) == 4
    resumed = Walk(config)
    resumed.load_state_dict(state)
    assert resumed.step == 4 and resumed.history == state["history"]
    resumed.fit()
    for other in (first, resumed):
        assert other.step == full.step and other.converged == full.converged
        assert torch.equal(other.position, full.position)
        assert torch.equal(torch.stack(other._visited), torch.stack(full._visited))
        assert torch.equal(other.model.weight, full.model.weight)
        assert torch.equal(other.generator.get_state(), full.generator.get_state())
        assert other._label == full._label
        untimed = [{k: v for k, v in h.items() if not k.startswith("time/")} for h in full.history]
        assert [
            {k: v for k, v in h.items() if not k.startswith("time/")} for h in other.history
        ] == untimed


def test_a_state_with_a_missing_or_foreign_key_is_refused_by_name():
    walk = Walk(WalkConfig())
    state = walk.state_dict()
    with pytest.raises(ValueError, match=r"Walk: the state lacks 'generator'; .* holds step, "):
        walk.load_state_dict({k: v for k, v in state.items() if k != "generator"})
    with pytest.raises(ValueError, match=r"the state has 'config', not part of it"):
        walk.load_state_dict({**state, "config": {}})


# ------------------------------------------------------------------ MaxEnt's planners
def _maxent(planner: str, **extra):
    world = gridworld(4, slip=0.1, discount=0.9)
    uniform = torch.full((16, 5), 0.2, dtype=torch.float64)
    demos = rollout(
        world.mdp, uniform, 10, max_length=8, generator=torch.Generator().manual_seed(0)
    )
    config = MaxEntConfig(planner=planner, max_steps=6, tol=0.0, **extra)
    return MaxEntIRL(
        world.mdp, world.features, LinearReward(world.features.shape[1]), demos, config=config
    )


def test_a_run_with_extrapolated_warm_starts_resumes_bit_for_bit():
    world = gridworld(17, slip=0.2, discount=0.95)  # 289 states: extrapolated warm starts
    expert = soft_value_iteration(world.mdp, world.true_reward).policy
    demos = ExpertVisitation(
        visitation=state_visitation(world.mdp, expert), start=world.mdp.initial
    )
    config = MaxEntConfig(max_steps=9, tol=0.0)

    def trainer():
        return MaxEntIRL(
            world.mdp, world.features, LinearReward(world.features.shape[1]), demos, config=config
        )

    whole = trainer()
    whole.fit()
    first = trainer()
    first.fit(steps=5)
    state = first.state_dict()
    assert len(state["planner"]["_extra_state"]["values"]) == 4
    resumed = trainer()
    resumed.load_state_dict(_through_torch_save(state))
    resumed.fit()
    assert [h["planner/n_iters"] for h in resumed.history] == [
        h["planner/n_iters"] for h in whole.history
    ]
    assert torch.equal(resumed.reward(), whole.reward())


def test_the_planner_table_is_the_config_s_choices():
    hints = typing.get_type_hints(MaxEntConfig)
    assert typing.get_args(hints["planner"]) == PLANNERS


@pytest.mark.parametrize("planner", ["value_iteration", "policy_iteration"])
def test_a_classic_planner_builds_no_soft_value_iteration(planner):
    trainer = _maxent(planner)
    assert not isinstance(trainer.planner, SoftValueIteration)
    trainer.fit(steps=2)
    state = trainer.state_dict()
    assert state["planner"] == {}
    fresh = _maxent(planner)
    fresh.load_state_dict(_through_torch_save(state))
    torch.testing.assert_close(fresh.fit().reward, trainer.fit().reward, rtol=0, atol=0)


def test_the_soft_planner_checkpoints_its_warm_starts_as_module_state():
    trainer = _maxent("soft")
    assert isinstance(trainer.planner, SoftValueIteration)
    trainer.fit(steps=3)
    warm = trainer.planner.get_extra_state()
    assert len(warm["values"]) == 1 and len(warm["adjoint"]) == 1  # (a small MDP)
    saved = trainer.planner.state_dict()
    assert set(saved) == {"_extra_state"}
    fresh = _maxent("soft")
    fresh.load_state_dict(_through_torch_save(trainer.state_dict()))
    assert torch.equal(fresh.planner.warm_values, trainer.planner.warm_values)
    assert torch.equal(fresh.planner.warm_adjoint, trainer.planner.warm_adjoint)
    assert torch.equal(fresh.fit().reward, trainer.fit().reward)
    with pytest.raises(ValueError, match=r"state 'values' must be None or a torch.float64 tensor"):
        fresh.planner.set_extra_state({"values": torch.zeros(3), "adjoint": None})
    with pytest.raises(ValueError, match="must be a dict of 'values' and 'adjoint'"):
        fresh.planner.set_extra_state({"values": None})
