"""End-to-end runs: every shipped config, exact resume after a kill, TensorBoard events."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from torch_irl import rollout
from torch_irl.envs import gridworld
from torch_irl.envs.file import load_world, save_world
from torch_irl.experiment import train_main
from torch_irl.experiment.layout import LOCK as LOCK_NAME

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = sorted((ROOT / "configs").glob("*.yaml"))
GRID = ROOT / "configs" / "gridworld_maxent.yaml"
QUICK = ["trainer.max_steps=4", "evaluation.n_episodes=10", "logging.checkpoint_every=2"]
COMMON = [
    "expert.n_demos=20",
    "evaluation.n_episodes=20",
    "evaluation.max_length=50",
    "logging.checkpoint_every=2",
    "logging.image_every=2",
    "logging.histogram_every=2",
]
#: A tiny budget per trainer (its own keys).
TINY = {
    "maxent": ["trainer.max_steps=3"],
    "apprenticeship": ["trainer.bounds=[0.0, 1.0, 4.0]"],
    "sarsa": ["trainer.n_episodes=40", "trainer.max_episode_steps=50", "trainer.n_parallel=8"],
    "lp_irl": [],
    "abbeel_ng": ["trainer.max_steps=3"],
    "mle": ["trainer.max_steps=3", "data.n_units=20", "data.n_periods=60"],
}
#: Trainers that learn a reward (the others learn a policy only).
REWARD_LEARNERS = {"maxent", "lp_irl", "abbeel_ng", "mle"}
RUN_FILES = {
    "config.yaml",
    "checkpoint.pt",
    "metrics.json",
    "policy.pt",
    "parameters.pt",
    "demos_train.npz",
    "tensorboard",
}


def _trainer(config: Path) -> str:
    return yaml.safe_load(config.read_text())["trainer"]["name"]


def test_the_shipped_configs_are_the_documented_ones():
    names = {p.stem for p in CONFIGS}
    assert names == {
        "gridworld_maxent",
        "gridworld_maxent_classic",
        "gridworld_maxent_2008",
        "gridworld_lp_irl",
        "gridworld_abbeel_ng",
        "objectworld_deep_maxent",
        "drone_maxent",
        "frozenlake_maxent",
        "gridworld_demos_file",
        "drone_apprenticeship",
        "drone_sarsa",
        "drone_sarsa_from_expert",
        "cliffwalking_sarsa",
        "bus_engine_mle",
        "gridworld_maxent_transfer",
        "gridworld_apprenticeship_transfer",
        "gridworld_sarsa_transfer",
        "drone_maxent_transfer",
        "drone_apprenticeship_transfer",
        "drone_sarsa_transfer",
    }
    quickstart = (ROOT / "docs" / "quickstart.md").read_text()
    assert all(f"`{p.name}`" in quickstart for p in CONFIGS)


#: Configs whose run end to end takes more than 5 s on two cores even with the overrides
#: (6-40 s): in CI's slow phase (the other configs run in the default tier).
SLOW_CONFIGS = {
    "drone_maxent",
    "drone_maxent_transfer",
    "drone_sarsa_transfer",
    "drone_apprenticeship_transfer",
}


@pytest.mark.parametrize(
    "config",
    [pytest.param(p, marks=pytest.mark.slow) if p.stem in SLOW_CONFIGS else p for p in CONFIGS],
    ids=lambda p: p.stem,
)
def test_every_shipped_config_runs_end_to_end(config, tmp_path, capsys):
    trainer = _trainer(config)
    overrides = [
        o for o in COMMON if not (config.stem == "gridworld_demos_file" and "n_demos" in o)
    ]
    args = [str(config), "--run-dir", str(tmp_path / "run")]
    for o in overrides + TINY[trainer]:
        args += ["--set", o]
    assert train_main(args) == 0
    run = tmp_path / "run"
    files = {p.name for p in run.iterdir()}
    assert files >= RUN_FILES
    metrics = json.loads((run / "metrics.json").read_text())
    assert np.isfinite(metrics["eval/policy_agreement"])
    policy = torch.load(run / "policy.pt")
    torch.testing.assert_close(
        policy.sum(-1)[policy.sum(-1) > 0], torch.ones_like(policy.sum(-1)[policy.sum(-1) > 0])
    )
    if trainer in REWARD_LEARNERS:
        assert metrics["steps"] <= 3
        # (after 3 steps the greedy policy of the reward may never arrive: then it is skipped)
        assert np.isfinite(metrics.get("eval/evd", np.nan)) or "eval/evd" in metrics["skipped"]
        reward = torch.load(run / "reward.pt")
        assert reward.ndim in (1, 2) and torch.isfinite(reward).all()
        if trainer == "abbeel_ng":
            assert "feature_distance.png" in files
    else:  # a policy learner: no reward, the reward metrics skipped with a reason
        assert "reward.pt" not in files
        for key in ("eval/evd", "eval/reward_correlation"):
            assert key not in metrics and "policy, not a reward" in metrics["skipped"][key]
        figure = "validation_curve.png" if trainer == "apprenticeship" else "learning_curve.png"
        assert figure in files
    assert "run directory" in capsys.readouterr().out


def _cli(args, **kw):
    return subprocess.Popen([sys.executable, str(ROOT / "train.py"), *args], **kw)


def _kill_after_a_step(proc: subprocess.Popen, checkpoint: Path) -> None:
    """SIGKILL ``proc`` once its checkpoint is past step 0 (a step-0 one is written first)."""
    deadline = time.monotonic() + 300
    while True:
        assert proc.poll() is None and time.monotonic() < deadline, "no checkpoint appeared"
        # written atomically: never half a file
        if checkpoint.exists() and torch.load(checkpoint, weights_only=True)["trainer"]["step"]:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)


def _full_and_killed(config: Path, common: list[str], tmp_path: Path) -> tuple[Path, Path]:
    """Run directories of an uninterrupted run and of the same run SIGKILLed mid-way."""
    full, killed = tmp_path / "full", tmp_path / "killed"
    assert _cli([str(config), "--run-dir", str(full), *common]).wait(timeout=600) == 0
    proc = _cli(
        [str(config), "--run-dir", str(killed), *common],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    _kill_after_a_step(proc, killed / "checkpoint.pt")
    proc.wait()
    return full, killed


RESUMED = {
    "gridworld_maxent": ["trainer.max_steps=60", "trainer.tol=0", "logging.checkpoint_every=5"],
    "drone_sarsa": [
        "trainer.n_episodes=3000",
        "trainer.max_episode_steps=300",
        "logging.checkpoint_every=2",
        "expert.n_demos=20",
        "evaluation.n_episodes=50",
    ],
    "drone_apprenticeship": [
        "logging.checkpoint_every=2",
        "expert.n_demos=120",
        "evaluation.n_episodes=50",
        "trainer.max_bound=512",  # 11 points: enough to be killed in the middle of the path
    ],
}


@pytest.mark.slow  # three training processes per config, one killed: in CI's slow phase
@pytest.mark.parametrize("name", list(RESUMED))
def test_resume_after_a_kill_ends_with_the_uninterrupted_parameters(tmp_path, name):
    config = ROOT / "configs" / f"{name}.yaml"
    common = []
    for o in [*RESUMED[name], "logging.image_every=0"]:
        common += ["--set", o]
    full, killed = _full_and_killed(config, common, tmp_path)
    state = torch.load(killed / "checkpoint.pt", weights_only=True)
    total = torch.load(full / "checkpoint.pt", weights_only=True)["trainer"]["step"]
    assert 0 < state["trainer"]["step"] < total, "the run was not killed mid-way"
    assert not (killed / "metrics.json").exists()

    assert _cli(["--resume", str(killed)]).wait(timeout=600) == 0
    assert torch.equal(torch.load(killed / "policy.pt"), torch.load(full / "policy.pt"))
    a, b = torch.load(full / "parameters.pt"), torch.load(killed / "parameters.pt")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    if (full / "reward.pt").exists():
        assert torch.equal(torch.load(killed / "reward.pt"), torch.load(full / "reward.pt"))
    ma = json.loads((full / "metrics.json").read_text())
    mb = json.loads((killed / "metrics.json").read_text())
    assert ma == mb


def test_resume_errors(tmp_path, capsys):
    assert train_main(["--resume", str(tmp_path)]) == 2
    assert "no such config file" in capsys.readouterr().err
    run = tmp_path / "run"
    run.mkdir()
    (run / "x").write_text("x")
    config = ROOT / "configs" / "gridworld_maxent.yaml"
    assert train_main([str(config), "--run-dir", str(run)]) == 2
    assert "exists and is not empty" in capsys.readouterr().err
    afile = tmp_path / "afile"  # (was said to exist and not be empty, to be resumed)
    afile.write_text("x")
    assert train_main([str(config), "--run-dir", str(afile)]) == 2
    assert f"run directory {afile} is a file, not a directory" in capsys.readouterr().err


def _events(run: Path):
    """The run's TensorBoard events (accumulator and tags) and its trainer history."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run / "tensorboard"), size_guidance={"images": 0, "histograms": 0})
    acc.Reload()
    history = torch.load(run / "checkpoint.pt", weights_only=True)["trainer"]["history"]
    return acc, acc.Tags(), history


def test_tensorboard_events_hold_the_documented_tags(tmp_path):
    config = ROOT / "configs" / "gridworld_maxent.yaml"
    args = [str(config), "--run-dir", str(tmp_path / "run")]
    for o in [
        "trainer.max_steps=6",
        "trainer.tol=0",
        "logging.checkpoint_every=3",
        "logging.image_every=3",
        "logging.histogram_every=3",
        "evaluation.n_episodes=20",
    ]:
        args += ["--set", o]
    assert train_main(args) == 0
    acc, tags, history = _events(tmp_path / "run")
    loss = [e.value for e in acc.Scalars("train/loss")]
    np.testing.assert_allclose(loss, [h["train/loss"] for h in history], rtol=1e-6)
    assert [e.step for e in acc.Scalars("train/loss")] == list(range(1, 7))
    for tag in (
        "irl/visitation_gap_linf",
        "planner/n_iters",
        "time/step_seconds",
        "eval/evd",
        "eval/success_rate",
        "eval/policy_agreement",
    ):
        assert tag in tags["scalars"], tag
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert acc.Scalars("eval/evd")[-1].value == pytest.approx(metrics["eval/evd"], rel=1e-6)
    for tag in ("images/true_reward", "images/learned_reward", "images/trajectories"):
        assert tag in tags["images"], tag
    assert len(acc.Images("images/learned_reward")) == 2  # at step 3 and at the end
    assert "params/weight" in tags["histograms"]
    assert "config/text_summary" in tags["tensors"]
    # The HParams summary lives in the run itself: no sub-run repeating every scalar.
    assert acc.PluginTagToContent("hparams")
    assert not (tmp_path / "run" / "tensorboard" / "hparams").exists()
    # Every logged tag is documented in the logging glossary.
    glossary = (ROOT / "docs" / "logging.md").read_text()
    for tag in tags["scalars"] + tags["images"]:
        assert f"`{tag}`" in glossary, tag


def test_histograms_images_and_evaluations_come_at_their_own_steps(tmp_path):
    # They were written only where a chunk of checkpoint_every steps ended: with
    # checkpoints every 7 steps, histograms every 5 came at 7, 14, 21, ...
    args = _args(
        ROOT / "configs" / "gridworld_maxent.yaml",
        tmp_path / "run",
        "trainer.max_steps=12",
        "trainer.tol=0",
        "logging.checkpoint_every=7",
        "logging.histogram_every=5",
        "logging.image_every=4",
        "evaluation.every=6",
        "evaluation.n_episodes=10",
    )
    assert train_main(args) == 0
    acc, _, _ = _events(tmp_path / "run")
    assert [e.step for e in acc.Histograms("params/weight")] == [5, 10, 12]  # 12: the end
    assert [e.step for e in acc.Images("images/learned_reward")] == [4, 8, 12]
    assert [e.step for e in acc.Scalars("eval/evd")] == [6, 12]
    checkpoint = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert checkpoint["trainer"]["step"] == 12


@pytest.mark.parametrize(
    "config, overrides",
    [
        ("drone_apprenticeship", TINY["apprenticeship"]),
        ("drone_sarsa_from_expert", TINY["sarsa"]),
        ("cliffwalking_sarsa", ["trainer.n_episodes=20", "trainer.name=q_learning"]),
    ],
)
def test_policy_learners_log_documented_tags(tmp_path, config, overrides):
    args = [str(ROOT / "configs" / f"{config}.yaml"), "--run-dir", str(tmp_path / "run")]
    for o in [*COMMON, *overrides, "logging.histogram_every=1"]:
        args += ["--set", o]
    assert train_main(args) == 0
    acc, tags, history = _events(tmp_path / "run")
    first = sorted(history[0])[0]
    np.testing.assert_allclose(
        [e.value for e in acc.Scalars(first)], [h[first] for h in history], rtol=1e-6
    )
    assert "eval/skipped/text_summary" in tags["tensors"]
    assert any(t.startswith("params/") for t in tags["histograms"])
    name = "validation_curve" if "apprenticeship" in config else "learning_curve"
    assert f"images/{name}" in tags["images"]
    glossary = (ROOT / "docs" / "logging.md").read_text()
    for tag in tags["scalars"] + tags["images"] + tags["histograms"]:
        assert f"`{tag}`" in glossary, tag


@pytest.mark.parametrize(
    "config, overrides",
    [
        ("gridworld_lp_irl", []),
        ("gridworld_abbeel_ng", ["trainer.max_steps=3"]),
        ("gridworld_maxent_2008", ["trainer.max_steps=3"]),
    ],
)
def test_classic_learners_log_documented_tags(tmp_path, config, overrides):
    args = [str(ROOT / "configs" / f"{config}.yaml"), "--run-dir", str(tmp_path / "run")]
    for o in [*COMMON, *overrides]:
        args += ["--set", o]
    assert train_main(args) == 0
    acc, tags, history = _events(tmp_path / "run")
    for key in history[0]:
        np.testing.assert_allclose(
            [e.value for e in acc.Scalars(key)], [h[key] for h in history], rtol=1e-6
        )
    for tag in ("eval/evd", "eval/reward_correlation", "eval/policy_agreement"):
        assert tag in tags["scalars"], tag
    assert "images/learned_reward" in tags["images"]
    glossary = (ROOT / "docs" / "logging.md").read_text()
    for tag in tags["scalars"] + tags["images"] + tags["histograms"]:
        assert f"`{tag}`" in glossary, tag


def test_world_file_round_trip_and_errors(tmp_path):
    world = gridworld(layout=["S.#", "..G"], slip=0.2, step_cost=0.1)
    path = tmp_path / "world.npz"
    save_world(world, path)
    again = load_world(path)
    assert torch.equal(again.mdp.to_dense(), world.mdp.to_dense())
    assert torch.equal(again.true_reward, world.true_reward)
    assert torch.equal(again.mdp.terminal, world.mdp.terminal)
    dense = tmp_path / "dense.npz"
    np.savez(
        dense,
        transitions=world.mdp.to_dense().numpy(),
        initial=world.mdp.initial.numpy(),
        discount=np.float64(0.9),
    )
    assert load_world(dense).mdp.n_states == 5
    bad = tmp_path / "bad.npz"
    np.savez(bad, transitions=world.mdp.to_dense().numpy(), discount=np.float64(0.9))
    with pytest.raises(ValueError, match=r"bad\.npz: missing array 'initial'"):
        load_world(bad)
    np.savez(bad, transitions=np.ones((2, 1, 2)), initial=np.array([1.0, 0.0]), discount=0.9)
    with pytest.raises(ValueError, match=r"bad\.npz: .*sum to 2"):
        load_world(bad)
    with pytest.raises(FileNotFoundError, match="no world file"):
        load_world(tmp_path / "none.npz")


def test_console_script_entry_point(tmp_path, capsys):
    import importlib

    import tomllib

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    module, _, name = scripts["torch-irl"].partition(":")
    main = getattr(importlib.import_module(module), name)  # what pyproject declares
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "usage: torch-irl COMMAND" in out and "  train   train from a YAML config" in out
    assert main(["fit"]) == 2 and "unknown command 'fit'" in capsys.readouterr().err
    config = ROOT / "configs" / "gridworld_maxent.yaml"
    args = [
        "train",
        str(config),
        "--run-dir",
        str(tmp_path / "r"),
        "--set",
        "trainer.max_steps=1",
        "--set",
        "evaluation.n_episodes=5",
    ]
    assert main(args) == 0 and (tmp_path / "r" / "metrics.json").exists()
    script = Path(sys.executable).parent / "torch-irl"
    # installed by pip install -e . (from this entry point: an older install names another)
    if script.exists() and f"from {module} import {name}" in script.read_text():
        out = subprocess.run([str(script), "--help"], capture_output=True, text=True)
        assert out.returncode == 0 and "train from a YAML config" in out.stdout


def test_a_run_from_a_demo_file_resumes_from_its_run_directory(tmp_path):
    config = ROOT / "configs" / "gridworld_demos_file.yaml"
    run = tmp_path / "run"
    args = [
        str(config),
        "--run-dir",
        str(run),
        "--set",
        "trainer.max_steps=2",
        "--set",
        "evaluation.n_episodes=5",
    ]
    assert train_main(args) == 0
    resolved = yaml.safe_load((run / "config.yaml").read_text())
    assert Path(resolved["expert"]["demos_file"]).is_absolute()
    assert train_main(["--resume", str(run)]) == 0  # finished: evaluates again, same result


def test_finite_horizon_and_random_worlds_run_end_to_end(tmp_path):
    from torch_irl.config import parse_config
    from torch_irl.experiment import run

    finite = {
        "world": {"kind": "gridworld", "layout": ["S...", "...G"], "discount": 1.0, "horizon": 6},
        "expert": {"policy": "soft", "temperature": 0.05, "n_demos": 30},
        "trainer": {"name": "maxent", "max_steps": 3},
        "evaluation": {"n_episodes": 20},
    }
    summary = run(parse_config(finite), tmp_path / "finite")
    assert 0 <= summary["eval/success_rate"] <= 1 and summary["steps"] == 3
    random = {
        "world": {"kind": "random", "n_states": 20, "n_actions": 3, "branching": 3},
        "expert": {"n_demos": 20, "max_length": 30},
        "reward": {"model": "mlp", "hidden_sizes": [8]},
        "trainer": {"name": "maxent", "max_steps": 3, "optimizer": "lbfgs", "lr": 0.1, "l2": 0.1},
    }
    summary = run(parse_config(random), tmp_path / "random")
    assert "eval/success_rate" not in summary and np.isfinite(summary["eval/evd"])


def _args(config: Path, run_dir: Path, *overrides: str) -> list[str]:
    args = [str(config), "--run-dir", str(run_dir)]
    for o in (*QUICK, *overrides):
        args += ["--set", o]
    return args


def _stats(run_dir: Path) -> dict[str, tuple[int, int]]:
    """Every data file's (mtime, size); the lock file records who holds the lock."""
    return {
        str(p.relative_to(run_dir)): (p.stat().st_mtime_ns, p.stat().st_size)
        for p in run_dir.rglob("*")
        if p.is_file() and p.name != LOCK_NAME
    }


@pytest.mark.slow  # an end-to-end run (the slow tier, in CI)
def test_resume_trains_on_the_saved_demonstrations_not_the_file(tmp_path):
    """A killed run resumed after its demos file changed ends as if nothing had changed."""
    demos = tmp_path / "demos.npz"
    demos.write_bytes((ROOT / "configs" / "data" / "gridworld_demos.npz").read_bytes())
    config = yaml.safe_load((ROOT / "configs" / "gridworld_demos_file.yaml").read_text())
    config["expert"]["demos_file"] = "demos.npz"
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config))
    common = ["--set", "trainer.max_steps=40", "--set", "trainer.tol=0"]
    common += ["--set", "logging.checkpoint_every=2", "--set", "evaluation.n_episodes=10"]
    full, killed = _full_and_killed(path, common, tmp_path)
    world = gridworld(layout=config["world"]["layout"], slip=config["world"]["slip"])
    other = rollout(
        world.mdp,
        torch.full((world.mdp.n_states, 5), 0.2, dtype=torch.float64),
        30,
        max_length=10,
        generator=torch.Generator().manual_seed(9),
    )
    other.save(demos)  # the file changes under the run
    assert _cli(["--resume", str(killed)]).wait(timeout=600) == 0
    assert torch.equal(torch.load(killed / "reward.pt"), torch.load(full / "reward.pt"))


def test_a_run_killed_before_its_first_checkpoint_resumes_from_step_0(tmp_path, capsys):
    full = tmp_path / "full"
    assert train_main(_args(GRID, full)) == 0
    early = tmp_path / "early"
    early.mkdir()
    (early / "config.yaml").write_text((full / "config.yaml").read_text())
    (early / LOCK_NAME).write_text("12345\n")  # a stale lock file from the dead run
    capsys.readouterr()
    assert train_main(["--resume", str(early)]) == 0
    assert "no checkpoint: starting at step 0" in capsys.readouterr().out
    assert torch.equal(torch.load(early / "reward.pt"), torch.load(full / "reward.pt"))
    fresh = tmp_path / "fresh"
    assert train_main(_args(GRID, fresh)) == 0
    assert torch.load(fresh / "checkpoint.pt", weights_only=True)["trainer"]["step"] == 4


def test_a_step_0_checkpoint_is_written_before_training(tmp_path, monkeypatch):
    from torch_irl.trainers.maxent import MaxEntIRL as Trainer

    def crash(self, steps=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "fit", crash)
    assert train_main(_args(GRID, tmp_path / "run")) == 130  # Ctrl-C: one line, status 130
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    assert state["trainer"]["step"] == 0


def test_resuming_a_finished_run_changes_nothing(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert train_main(_args(GRID, run_dir)) == 0
    before = _stats(run_dir)
    capsys.readouterr()
    assert train_main(["--resume", str(run_dir)]) == 0
    assert "is finished" in capsys.readouterr().out
    after = _stats(run_dir)
    assert after == before  # no new event file, no rewritten metrics


def test_metrics_json_is_plain_json(tmp_path):
    run_dir = tmp_path / "run"
    assert train_main(_args(GRID, run_dir)) == 0
    metrics = json.loads((run_dir / "metrics.json").read_text())
    plain = int | float | str | bool | dict | list
    assert all(isinstance(v, plain) for v in metrics.values()), metrics
    assert all(isinstance(w, str) for w in metrics["warnings"])


def test_clear_errors_instead_of_tracebacks(tmp_path, capsys):
    cases = [
        (["world.horizon=5", "expert.max_length=10"], "expert.max_length: 10 decisions exceed"),
        ([f"seed={2**70}"], "seed: must be an integer in [0, 2^32)"),
        (["trainer.optimizer=sparseadam"], "unknown optimizer 'sparseadam'"),
        (["device=meta"], "device: must be 'cpu'"),
        (["evaluation.n_episodes=1000000000"], "evaluation.n_episodes: 1000000000 evaluation"),
        (["world.layout=null", "world.size=31623"], "world: a gridworld of 1000014129 cells"),
    ]
    for overrides, message in cases:
        assert train_main(_args(GRID, tmp_path / "run", *overrides)) == 2, overrides
        err = capsys.readouterr().err
        assert message in err and len(err.splitlines()) == 1, (overrides, err)
        assert not (tmp_path / "run").exists()


def test_a_run_explains_itself_on_the_console(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert train_main([*_args(GRID, run_dir), "--set", "trainer.tol=0"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0] == f"run directory: {run_dir}"  # at the start
    progress = [line for line in lines if line.startswith("step ")]
    assert progress and progress[-1].startswith("step 4/4  loss ")  # not a terminal
    assert "stopped: step budget reached (4 steps)" in out
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["status"].startswith("step budget reached")
    capsys.readouterr()
    assert train_main([*_args(GRID, tmp_path / "met"), "--set", "trainer.tol=10"]) == 0
    assert "stopped: converged: ‖μ̃ − D‖∞" in capsys.readouterr().out


def test_pictures_are_files_and_evaluation_can_be_a_curve(tmp_path):
    run_dir = tmp_path / "run"
    assert train_main([*_args(GRID, run_dir), "--set", "evaluation.every=2"]) == 0
    for name in ("true_reward", "learned_reward", "trajectories"):
        assert (run_dir / f"{name}.png").stat().st_size > 1000
    acc, _, _ = _events(run_dir)
    assert [e.step for e in acc.Scalars("eval/evd")] == [2, 4]


def test_frozenlake_runs_draw_pictures(tmp_path):
    pytest.importorskip("gymnasium")
    run_dir = tmp_path / "run"
    config = ROOT / "configs" / "frozenlake_maxent.yaml"
    assert train_main(_args(config, run_dir, "expert.n_demos=20")) == 0
    _, tags, _ = _events(run_dir)
    assert {"images/true_reward", "images/learned_reward"} <= set(tags["images"])
    assert (run_dir / "trajectories.png").exists()


def test_the_console_script_lists_its_commands(capsys):
    from torch_irl.sweep.cli import main

    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "commands:" in out and "train" in out and "torch-irl train --help" in out
