"""Run directories against links, changed inputs and every way a run can stop.

The oracle throughout is the uninterrupted run: a resumed run must end with its results bit
for bit (parameters, policy, reward, metrics.json, the trainer's state and history), or be
refused with one line saying what to do. Runs are stopped the way the real thing does it:
SIGKILL at a chosen write (a driver process patches the atomic write to kill itself before,
during or after it), or Ctrl-C.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
import torch
import yaml
from test_experiment import GRID, QUICK, _args, _stats

from torch_irl import Demonstrations
from torch_irl.config import load_config
from torch_irl.envs import gridworld
from torch_irl.envs.file import save_world
from torch_irl.experiment import layout, run, train_main
from torch_irl.experiment.rundir import RunLock, create_unique
from torch_irl.files import atomic_write_text, is_temporary
from torch_irl.logger import RunLogger

ROOT = Path(__file__).resolve().parents[2]

#: A small run: a 3 × 3 grid, a validation split, 6 steps, a checkpoint every 2.
TINY: dict[str, Any] = {
    "seed": 0,
    "world": {
        "kind": "gridworld",
        "layout": ["S..", ".#.", "..G"],
        "slip": 0.1,
        "step_cost": 0.05,
        "discount": 0.9,
    },
    "expert": {
        "policy": "soft",
        "temperature": 0.05,
        "n_demos": 24,
        "max_length": 20,
        "validation_fraction": 0.25,
    },
    "features": {"kind": "one_hot"},
    "trainer": {"name": "maxent", "lr": 0.1, "max_steps": 6, "tol": 0.0},
    "evaluation": {"n_episodes": 10, "max_length": 20},
    "logging": {"checkpoint_every": 2, "histogram_every": 2, "progress": False},
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The uninterrupted run, and the same run stopped by Ctrl-C at step 3 (its last
    checkpoint is of step 2)."""
    root = tmp_path_factory.mktemp("runs")
    config = root / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY))
    full, stopped = root / "full", root / "stopped"
    assert train_main([str(config), "--run-dir", str(full)]) == 0
    real = RunLogger.__call__

    def ctrl_c_at_step_3(self, step, metrics):
        real(self, step, metrics)
        if step == 3:
            raise KeyboardInterrupt

    err = io.StringIO()
    with pytest.MonkeyPatch.context() as patch, contextlib.redirect_stderr(err):
        patch.setattr(RunLogger, "__call__", ctrl_c_at_step_3)
        assert train_main([str(config), "--run-dir", str(stopped)]) == 130
    return SimpleNamespace(config=config, full=full, stopped=stopped, message=err.getvalue())


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, symlinks=True)
    return dst


def _snapshot(run_dir: Path) -> dict[str, bytes]:
    """Every file's bytes (links as their targets' names), but the lock's PID."""
    return {
        str(p.relative_to(run_dir)): os.readlink(p).encode() if p.is_symlink() else p.read_bytes()
        for p in sorted(run_dir.rglob("*"))
        if (p.is_file() or p.is_symlink()) and p.name != layout.LOCK
    }


def _same(a: Any, b: Any, where: str = "") -> None:
    """Equal bit for bit, but for wall-clock metrics (``time/...``)."""
    if isinstance(a, dict):
        keys = {k for k in a if not str(k).startswith("time/")}
        assert keys == {k for k in b if not str(k).startswith("time/")}, where
        for k in keys:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, float) and math.isnan(a):
        assert isinstance(b, float) and math.isnan(b), where
    else:
        assert a == b, where


def _assert_same_run(full: Path, other: Path) -> None:
    """``other`` holds the uninterrupted run's results, and no temporary file."""
    for name in ("policy.pt", "parameters.pt", "reward.pt"):
        _same(torch.load(full / name), torch.load(other / name), name)
    _same(
        json.loads((full / "metrics.json").read_text()),
        json.loads((other / "metrics.json").read_text()),
    )
    a = torch.load(full / "checkpoint.pt", weights_only=True)
    b = torch.load(other / "checkpoint.pt", weights_only=True)
    _same(a, b, "checkpoint")
    for name in layout.DEMOS:
        x, y = Demonstrations.load(full / name), Demonstrations.load(other / name)
        _same([x.states, x.actions, x.lengths], [y.states, y.actions, y.lengths], name)
    assert {p.name for p in full.glob("*.png")} == {p.name for p in other.glob("*.png")}
    assert not [p.name for p in other.iterdir() if is_temporary(p.name)]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


# ------------------------------------------------------ links: nothing written outside
def test_a_lock_file_that_is_a_link_is_refused_and_its_target_untouched(runs, tmp_path, capsys):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    run_dir = _copy(runs.stopped, tmp_path / "run")
    (run_dir / layout.LOCK).unlink()
    (run_dir / layout.LOCK).symlink_to("../victim.txt")
    before = _snapshot(run_dir)
    assert train_main(["--resume", str(run_dir)]) == 2
    assert f"{run_dir / layout.LOCK} is a symbolic link" in _one_line(capsys)
    empty = tmp_path / "empty"  # a fresh run into a directory holding such a lock
    empty.mkdir()
    (empty / layout.LOCK).symlink_to("../victim.txt")
    assert train_main([str(runs.config), "--run-dir", str(empty)]) == 2
    assert f"{empty / layout.LOCK} is a symbolic link" in _one_line(capsys)
    with pytest.raises(Exception, match="is a symbolic link"):  # the lock itself, O_NOFOLLOW
        RunLock(empty).__enter__()
    assert victim.read_text() == "precious\n"
    assert _snapshot(run_dir) == before and [p.name for p in empty.iterdir()] == [layout.LOCK]


@pytest.mark.parametrize(
    "entry",
    [
        "tensorboard",
        "tensorboard/<events>",
        "checkpoint.pt",
        "config.yaml",
        "metrics.json",
        "demos_train.npz",
        "demos_validation.npz",
        "policy.pt",
        "learned_reward.png",
    ],
)
def test_links_where_a_run_writes_are_refused(runs, tmp_path, capsys, entry):
    run_dir = _copy(runs.stopped, tmp_path / "run")
    outside = tmp_path / "outside"
    outside.mkdir()
    if entry == "tensorboard/<events>":
        path = next((run_dir / "tensorboard").iterdir())
    else:
        path = run_dir / entry
    if path.exists():
        shutil.move(path, outside / path.name)
    else:  # an output the stopped run has not written yet
        (outside / path.name).write_bytes(b"elsewhere")
    path.symlink_to(outside / path.name)
    before, inside = _snapshot(outside), _snapshot(run_dir)
    assert train_main(["--resume", str(run_dir)]) == 2
    assert f"{path} is a symbolic link (to {outside / path.name})" in _one_line(capsys)
    assert _snapshot(outside) == before and _snapshot(run_dir) == inside


def test_an_atomic_write_replaces_a_link_not_what_it_points_to(tmp_path):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious\n")
    link = tmp_path / "run" / "metrics.json"
    link.parent.mkdir()
    link.symlink_to(victim)
    atomic_write_text(link, "{}\n")
    assert not link.is_symlink() and link.read_text() == "{}\n"
    assert victim.read_text() == "precious\n"


def test_a_failed_atomic_write_names_its_file_and_leaves_no_temporary(tmp_path):
    from torch_irl.files import atomic_write

    def full(f):
        f.write(b"half")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # as a write to a full disk

    with pytest.raises(OSError, match="No space left") as caught:
        atomic_write(tmp_path / "policy.pt", full)
    assert caught.value.filename == str(tmp_path / "policy.pt")
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------- inputs recorded and checked on resume
def test_ctrl_c_is_one_line_and_the_run_resumes_to_the_same_results(runs, tmp_path):
    assert runs.message == (
        f"interrupted at step 3; resume with: python train.py --resume {runs.stopped} "
        "(it continues from the checkpoint of step 2)\n"
    )
    run_dir = _copy(runs.stopped, tmp_path / "run")
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)  # intact
    assert state["trainer"]["step"] == 2 and not (run_dir / "metrics.json").exists()
    assert train_main(["--resume", str(run_dir)]) == 0
    _assert_same_run(runs.full, run_dir)


def _edit_checkpoint(run_dir: Path, edit) -> None:
    path = run_dir / "checkpoint.pt"
    state = torch.load(path, weights_only=True)
    edit(state)
    torch.save(state, path)


def _cut_demos(path: Path, n: int) -> None:
    Demonstrations.load(path).subset(torch.arange(n)).save(path)


def _widen(state: dict, extra: tuple[int, ...]) -> None:
    weight = state["trainer"]["model"]["weight"]
    state["trainer"]["model"]["weight"] = torch.zeros(*weight.shape[:1], *extra, dtype=weight.dtype)


CHANGES = {
    "validation file deleted": (
        lambda d: (d / layout.DEMOS[1]).unlink(),
        f"{layout.DEMOS[1]} is missing, and the checkpoint has it as an input",
    ),
    "training file cut to 5 trajectories": (
        lambda d: _cut_demos(d / layout.DEMOS[0], 5),
        f"{layout.DEMOS[0]} differs from the demonstrations the checkpoint has",
    ),
    "a validation file where none was": (
        lambda d: _edit_checkpoint(d, lambda s: s["inputs"].update({layout.DEMOS[1]: None})),
        f"{layout.DEMOS[1]} is not an input of the run",
    ),
    "step 10⁹": (
        lambda d: _edit_checkpoint(d, lambda s: s["trainer"].update(step=10**9)),
        "step 1000000000 (with 2 history entries",
    ),
    "history shorter than the step": (
        lambda d: _edit_checkpoint(d, lambda s: s["trainer"]["history"].pop()),
        "step 2 (with 1 history entries",
    ),
    "a key missing": (
        lambda d: _edit_checkpoint(d, lambda s: s["trainer"].pop("optimizer")),
        "checkpoint.pt: trainer.optimizer is missing",
    ),
    "a foreign key": (
        lambda d: _edit_checkpoint(d, lambda s: s["trainer"]["model"].update(extra=torch.ones(1))),
        "checkpoint.pt: trainer.model.extra is not part of this trainer's state",
    ),
    "a weight of the wrong size": (
        lambda d: _edit_checkpoint(
            d, lambda s: s["trainer"]["model"].update(weight=torch.zeros(3, dtype=torch.float64))
        ),
        "size mismatch for weight",
    ),
    "a weight of the wrong shape": (
        lambda d: _edit_checkpoint(d, lambda s: _widen(s, (2,))),
        "checkpoint.pt: trainer.model.weight is a torch.float64 tensor of shape (8, 2)",
    ),
    "a version-1 checkpoint": (
        lambda d: _edit_checkpoint(d, lambda s: s.update(version=1)),
        "checkpoint version 1, this torch_irl reads 3 (version 3 stores a trainer's state",
    ),
    "another world": (
        lambda d: _edit_checkpoint(d, lambda s: s["inputs"].update(world="0" * 64)),
        "builds a world that differs from the one the checkpoint records",
    ),
}


@pytest.mark.parametrize("change", list(CHANGES))
def test_resume_refuses_changed_or_missing_inputs_in_one_line(runs, tmp_path, capsys, change):
    edit, message = CHANGES[change]
    run_dir = _copy(runs.stopped, tmp_path / "run")
    edit(run_dir)
    before = _snapshot(run_dir)
    assert train_main(["--resume", str(run_dir)]) == 2
    err = _one_line(capsys)
    assert message in err, err
    assert _snapshot(run_dir) == before  # nothing written


def test_a_changed_world_file_is_refused_naming_it(tmp_path, capsys):
    world = tmp_path / "world.npz"
    save_world(gridworld(layout=["S..", ".#.", "..G"], slip=0.1, discount=0.9), world)
    config = {**TINY, "world": {"kind": "file", "path": str(world)}}
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(config))
    run_dir = tmp_path / "run"
    assert train_main([str(path), "--run-dir", str(run_dir)]) == 0
    (run_dir / "metrics.json").unlink()  # killed before its metrics.json
    save_world(gridworld(layout=["S..", ".#.", "..G"], slip=0.2, discount=0.9), world)
    assert train_main(["--resume", str(run_dir)]) == 2
    assert f"world.path {world}" in _one_line(capsys)


@pytest.mark.parametrize(
    "left",
    [
        ("config.yaml",),
        ("config.yaml", layout.DEMOS[0]),  # killed between the two demonstration files
        ("config.yaml", *layout.DEMOS),
    ],
    ids=["config", "training demos", "both demos"],
)
def test_a_run_killed_before_its_first_checkpoint_resumes_to_the_same_results(runs, tmp_path, left):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    for name in (layout.LOCK, *left):
        shutil.copy(runs.full / name, run_dir / name)
    assert train_main(["--resume", str(run_dir)]) == 0
    _assert_same_run(runs.full, run_dir)


def test_before_the_first_checkpoint_saved_demos_must_be_the_configs(runs, tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    for name in ("config.yaml", layout.DEMOS[0]):
        shutil.copy(runs.full / name, run_dir / name)
    _cut_demos(run_dir / layout.DEMOS[0], 5)
    assert train_main(["--resume", str(run_dir)]) == 2
    err = _one_line(capsys)
    assert f"{run_dir / layout.DEMOS[0]} differs from the demonstrations config.yaml has" in err


def test_a_run_killed_before_its_config_yaml_is_started_again(runs, tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / layout.LOCK).write_text("12345\n")  # the dead run's lock file
    (run_dir / ".config.yaml.q7_x2k9a.tmp").write_text("seed: 0\nwor")  # its torn write
    assert train_main(["--resume", str(run_dir)]) == 2
    err = _one_line(capsys)
    assert f"no such config file {run_dir / 'config.yaml'}" in err
    assert f"start the run again with: python train.py CONFIG --run-dir {run_dir}" in err
    assert train_main([str(runs.config), "--run-dir", str(run_dir)]) == 0
    _assert_same_run(runs.full, run_dir)


@pytest.mark.parametrize(
    "metrics", [None, b"{not json", b"[1, 2]", b'{"steps": 5}', b"\xff\xfe"], ids=repr
)
def test_a_finished_run_without_a_readable_metrics_json_is_evaluated_again(runs, tmp_path, metrics):
    """metrics.json is derived from the final checkpoint by a seeded evaluation, so writing
    it again gives the uninterrupted run's file; an error would leave the run unusable."""
    run_dir = _copy(runs.full, tmp_path / "run")
    if metrics is None:
        (run_dir / "metrics.json").unlink()  # killed before it was written
    else:
        (run_dir / "metrics.json").write_bytes(metrics)
    assert train_main(["--resume", str(run_dir)]) == 0
    _assert_same_run(runs.full, run_dir)


def test_resume_removes_the_temporary_files_of_killed_writes_only(runs, tmp_path, capsys):
    run_dir = _copy(runs.stopped, tmp_path / "run")
    stale = [run_dir / ".checkpoint.pt.k2j_9x0a.tmp", run_dir / ".metrics.json.abcdefgh.tmp"]
    kept = [
        run_dir / "notes.tmp",
        run_dir / ".checkpoint.pt.tmp",
        run_dir / ".policy.pt.abc.tmp",
        run_dir / "tensorboard" / ".x.abcdefgh.tmp",
    ]
    for path in stale + kept:
        path.write_bytes(b"torn")
    with RunLock(run_dir):  # a run holds the directory: nothing is removed
        assert train_main(["--resume", str(run_dir)]) == 2
    assert "in use by process" in _one_line(capsys)
    assert all(p.exists() for p in stale + kept)
    assert train_main(["--resume", str(run_dir)]) == 0
    assert not any(p.exists() for p in stale) and all(p.exists() for p in kept)


# -------------------------------------------------------------------- one line, not a trace
@pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_full_disk_under_tensorboard_is_one_line(runs, tmp_path, capsys, monkeypatch):
    """TensorBoard writes from a thread of its own, whose traceback (17 lines) came first."""
    from tensorboard.compat.tensorflow_stub.io.gfile import LocalFileSystem

    real, writes = LocalFileSystem._write, []

    def full(self, filename, content, mode):
        if "tfevents" in str(filename):
            writes.append(filename)
            if len(writes) > 3:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, filename, content, mode)

    monkeypatch.setattr(LocalFileSystem, "_write", full)
    run_dir = tmp_path / "run"
    assert train_main([str(runs.config), "--run-dir", str(run_dir)]) == 1
    err = capsys.readouterr().err
    assert err == f"error: {run_dir / 'tensorboard'}: {os.strerror(errno.ENOSPC)}\n"
    assert torch.load(run_dir / "checkpoint.pt", weights_only=True)["version"] == 3


# ------------------------------------------------------- killed for real, at every point
#: Runs train.py, killing itself with a signal at the n-th atomic write of a file: before it,
#: during it (a torn temporary file is left) or after it; ".lock": before taking the lock.
DRIVER = r"""
import os, signal, sys
from pathlib import Path
import torch_irl.data.demonstrations as demonstrations
import torch_irl.files as files
from torch_irl.experiment import rundir, train_main

name, nth, when, sig = sys.argv[1], int(sys.argv[2]), sys.argv[3], getattr(signal, sys.argv[4])
real, seen = files.atomic_write, []
# Ctrl-C as in a terminal, whatever this process inherited: a shell's background job starts
# with SIGINT ignored, and Python then installs no KeyboardInterrupt handler.
signal.signal(signal.SIGINT, signal.default_int_handler)

def stop():
    os.kill(os.getpid(), sig)

def atomic_write(path, write):
    if Path(path).name == name:
        seen.append(path)
        if len(seen) == nth:
            if when == "before":
                stop()
            elif when == "during":
                def torn(f):
                    f.write(b"torn")
                    f.flush()
                    stop()
                return real(path, torn)
            else:
                real(path, write)
                stop()
                return None
    return real(path, write)

files.atomic_write = demonstrations.atomic_write = atomic_write
if name == ".lock":
    rundir.RunLock.__enter__ = lambda self: stop()
sys.exit(train_main(sys.argv[5:]))
"""

#: point: (file, its n-th write, kill before / during / after it, signal).
POINTS = {
    "after mkdir": (layout.LOCK, 1, "before", "SIGKILL"),
    "after the lock": ("config.yaml", 1, "before", "SIGKILL"),
    "writing config.yaml": ("config.yaml", 1, "during", "SIGKILL"),
    "after config.yaml": (layout.DEMOS[0], 1, "before", "SIGKILL"),
    "between the demo files": (layout.DEMOS[1], 1, "before", "SIGKILL"),
    "after the step-0 checkpoint": ("checkpoint.pt", 1, "after", "SIGKILL"),
    "writing a checkpoint mid-training": ("checkpoint.pt", 3, "during", "SIGKILL"),
    "writing a picture": ("learned_reward.png", 1, "during", "SIGKILL"),
    "before metrics.json": ("metrics.json", 1, "before", "SIGKILL"),
    "ctrl-c mid-training": ("checkpoint.pt", 3, "before", "SIGINT"),
}
#: Points before config.yaml: nothing to resume, the directory takes the run again.
NOTHING_TO_RESUME = ("after mkdir", "after the lock", "writing config.yaml")


@pytest.mark.slow
def test_a_run_killed_at_any_point_ends_as_the_uninterrupted_one(runs, tmp_path, capsys):
    started = {}
    for point, (name, nth, when, sig) in POINTS.items():
        run_dir = tmp_path / point.replace(" ", "_")
        argv = [name, str(nth), when, sig, str(runs.config), "--run-dir", str(run_dir)]
        started[point] = (
            run_dir,
            subprocess.Popen(
                [sys.executable, "-c", DRIVER, *argv],
                cwd=ROOT,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            ),
        )
    for point, (run_dir, proc) in started.items():
        _, err = proc.communicate(timeout=600)
        name, _, when, sig = POINTS[point]
        if sig == "SIGKILL":
            assert proc.returncode == -signal.SIGKILL, (point, err)
        else:  # Ctrl-C before the checkpoint of step 4: one line, the one of step 2 intact
            assert proc.returncode == 130, (point, err)
            assert err == (
                f"interrupted at step 4; resume with: python train.py --resume {run_dir} "
                "(it continues from the checkpoint of step 2)\n"
            )
        assert run_dir.is_dir(), point
        torn = [p for p in run_dir.iterdir() if is_temporary(p.name)]
        assert bool(torn) == (when == "during"), (point, torn)
        capsys.readouterr()
        if point in NOTHING_TO_RESUME:
            assert train_main(["--resume", str(run_dir)]) == 2, point
            assert "start the run again with" in _one_line(capsys), point
            assert train_main([str(runs.config), "--run-dir", str(run_dir)]) == 0, point
        else:
            assert train_main(["--resume", str(run_dir)]) == 0, point
        _assert_same_run(runs.full, run_dir)


#: Each trainer on a small budget.
TRAINERS = {
    "maxent": ("gridworld_maxent", ["trainer.max_steps=3"]),
    "lp_irl": ("gridworld_lp_irl", []),
    "abbeel_ng": ("gridworld_abbeel_ng", ["trainer.max_steps=3"]),
    "apprenticeship": ("drone_apprenticeship", ["trainer.bounds=[0.0, 1.0, 4.0]"]),
    "sarsa": (
        "drone_sarsa",
        ["trainer.n_episodes=40", "trainer.max_episode_steps=50", "trainer.n_parallel=8"],
    ),
}


@pytest.mark.parametrize(
    "trainer",
    [t if t == "maxent" else pytest.param(t, marks=pytest.mark.slow) for t in TRAINERS],
)
def test_every_trainers_checkpoint_passes_the_checks(trainer, tmp_path, capsys):
    """The checks of a checkpoint's trainer state (keys, dtypes, shapes but the first, step)
    accept what each trainer writes at its end, where its records have grown most: a run
    killed before its metrics.json is evaluated again to the same file."""
    config, budget = TRAINERS[trainer]
    args = [str(ROOT / "configs" / f"{config}.yaml"), "--run-dir", str(tmp_path / "full")]
    for o in [*budget, "expert.n_demos=20", "evaluation.n_episodes=10"]:
        args += ["--set", o]
    assert train_main(args) == 0
    run_dir = _copy(tmp_path / "full", tmp_path / "run")
    (run_dir / "metrics.json").unlink()
    capsys.readouterr()
    assert train_main(["--resume", str(run_dir)]) == 0
    assert "resuming at step" in capsys.readouterr().out
    a, b = (json.loads((d / "metrics.json").read_text()) for d in (tmp_path / "full", run_dir))
    assert a == b


def test_runs_started_in_the_same_second_get_their_own_directories(tmp_path, monkeypatch):
    assert create_unique(tmp_path / "r") == tmp_path / "r"
    assert create_unique(tmp_path / "r") == tmp_path / "r-2"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(
        "torch_irl.experiment.loop.default_run_dir", lambda config: Path("runs") / "same"
    )
    config = load_config(GRID, QUICK)
    run(config)
    run(load_config(GRID, [*QUICK, "seed=1"]))
    first, second = tmp_path / "runs" / "same", tmp_path / "runs" / "same-2"
    assert yaml.safe_load((first / "config.yaml").read_text())["seed"] == 0
    assert yaml.safe_load((second / "config.yaml").read_text())["seed"] == 1
    a, b = torch.load(first / "reward.pt"), torch.load(second / "reward.pt")
    assert not torch.equal(a, b)


def test_a_locked_run_directory_is_refused_naming_the_holder(tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    with RunLock(run_dir):
        assert train_main(_args(GRID, run_dir)) == 2
        assert f"in use by process {os.getpid()}" in capsys.readouterr().err
        assert train_main(["--resume", str(run_dir)]) == 2
    assert [p.name for p in run_dir.iterdir()] == [layout.LOCK]  # nothing written
    assert train_main(_args(GRID, run_dir)) == 0  # the lock is released


def test_a_second_process_into_a_running_directory_is_refused(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from pathlib import Path; "
            "from torch_irl.experiment.rundir import RunLock; "
            f"lock = RunLock(Path({str(run_dir)!r})).__enter__(); print('locked', flush=True); "
            "time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        out = subprocess.run(
            [sys.executable, str(ROOT / "train.py"), *_args(GRID, run_dir)],
            capture_output=True,
            text=True,
        )
        assert out.returncode == 2 and f"in use by process {holder.pid}" in out.stderr
    finally:
        holder.kill()
        holder.wait()


def test_resume_refuses_an_edited_config_naming_the_keys(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert train_main(_args(GRID, run_dir)) == 0
    path = run_dir / "config.yaml"
    config = yaml.safe_load(path.read_text())
    config["trainer"]["lr"] = 0.5
    config["world"]["slip"] = 0.3
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    before = _stats(run_dir)
    capsys.readouterr()
    assert train_main(["--resume", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert "trainer.lr: 0.1 → 0.5" in err and "world.slip" in err
    assert _stats(run_dir) == before


@pytest.mark.parametrize("kind", ["code", "truncated", "garbage", "empty", "foreign"])
def test_unsafe_or_broken_checkpoints_are_refused(tmp_path, capsys, kind):
    run_dir = tmp_path / "run"
    assert train_main(_args(GRID, run_dir)) == 0
    (run_dir / "metrics.json").unlink()
    path = run_dir / "checkpoint.pt"
    good = path.read_bytes()
    if kind == "code":  # a pickle that would run code if unpickled freely
        torch.save({"version": 1, "config": {}, "trainer": {"x": os.system}}, path)
    elif kind == "truncated":
        path.write_bytes(good[: len(good) // 2])
    elif kind == "garbage":
        path.write_bytes(b"not a checkpoint at all")
    elif kind == "empty":
        path.write_bytes(b"")
    else:
        torch.save({"weights": torch.ones(2)}, path)
    capsys.readouterr()
    assert train_main(["--resume", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert "checkpoint.pt" in err and "Traceback" not in err and len(err.splitlines()) == 1


def test_a_run_directory_that_is_a_file_is_one_line(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("x")
    assert train_main(_args(GRID, target)) == 2
    err = capsys.readouterr().err
    assert str(target) in err and len(err.splitlines()) == 1


def test_an_uncreatable_run_directory_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert train_main(_args(GRID, blocker / "run")) == 2  # its parent is a file
    err = capsys.readouterr().err
    assert "cannot create run directory" in err and len(err.splitlines()) == 1


def test_a_full_disk_mid_run_is_one_line(tmp_path, capsys, monkeypatch):
    import errno

    import torch_irl.files as files

    real = files.atomic_write

    def full(path, write):
        if Path(path).name == "metrics.json":
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(path, write)

    monkeypatch.setattr(files, "atomic_write", full)
    run_dir = tmp_path / "run"
    assert train_main(_args(GRID, run_dir)) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"error: {run_dir / 'metrics.json'}: No space left on device"
    assert (run_dir / "checkpoint.pt").exists()  # what was written stays
