"""Sweeps on a local Ray instance: the run directories, the table against the trials' own
metrics.json files and textbook t-intervals, the figure, resume after a SIGKILL without
running a finished trial again, and every bad sweep file. (A failing trial is recorded in
tests/sweep/test_sweep_safety.py, in the sweep that holds its directory.)"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[ray]')")
# Under pytest-xdist (make test), the tests of a local Ray cluster share one worker.
pytestmark = pytest.mark.xdist_group("ray")

from torch_irl.sweep import SweepError, load_sweep, run_sweep, summarise  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BASE = ROOT / "configs" / "gridworld_maxent.yaml"
TINY = [
    "trainer.max_steps=3",
    "expert.n_demos=20",
    "evaluation.n_episodes=20",
    "logging.tensorboard=false",
    "logging.progress=false",
]
#: t_{0.975, ν} for ν = 1 (a textbook table).
T_975 = {1: 12.706204736}


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def _sweep_file(tmp_path: Path, grid: dict, **extra) -> Path:
    import yaml

    data = {"base": str(BASE), "grid": grid, "seeds": 2, "set": TINY, **extra}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.slow  # an end-to-end run (the slow tier, in CI)
def test_a_sweep_end_to_end(local_ray, tmp_path):
    spec = load_sweep(_sweep_file(tmp_path, {"trainer.lr": [0.05, 0.2]}))
    table = run_sweep(spec, root=tmp_path / "runs")
    sweep_dir = tmp_path / "runs" / "tiny"
    assert table["failed"] == 0 and len(table["trials"]) == 4
    for row in table["trials"]:
        run = sweep_dir / row["trial"]
        assert {"config.yaml", "checkpoint.pt", "metrics.json", "policy.pt"} <= {
            p.name for p in run.iterdir()
        }
        metrics = json.loads((run / "metrics.json").read_text())
        assert row["status"] == "done" and row["eval/evd"] == metrics["eval/evd"]
        config = (run / "config.yaml").read_text()
        assert f"lr: {row['trainer.lr']}" in config and f"seed: {row['seed']}" in config
    for entry in table["summary"]:
        values = [r["eval/evd"] for r in table["trials"] if r["trainer.lr"] == entry["trainer.lr"]]
        mean, se = np.mean(values), np.std(values, ddof=1) / math.sqrt(2)
        assert entry["eval/evd"]["mean"] == pytest.approx(mean)
        assert entry["eval/evd"]["se"] == pytest.approx(se)
        assert entry["eval/evd"]["sd"] == pytest.approx(np.std(values, ddof=1))
        assert entry["eval/evd"]["ci95"] == pytest.approx(
            [mean - T_975[1] * se, mean + T_975[1] * se]
        )
    assert (sweep_dir / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    csv = (sweep_dir / "sweep.csv").read_text().splitlines()
    assert len(csv) == 5 and csv[0].startswith("trial,trainer.lr,seed,status")
    # --summarise rebuilds the same table from the run directories.
    again = summarise(sweep_dir)
    assert again["trials"] == table["trials"] and again["summary"] == table["summary"]


@pytest.mark.slow  # Ray, a kill and a resume: in CI's slow phase
def test_resume_after_a_kill_skips_finished_trials(tmp_path):
    sweep = _sweep_file(tmp_path, {"trainer.lr": [0.02, 0.05, 0.1, 0.2]}, seeds=1)
    full_root, killed_root = tmp_path / "full", tmp_path / "killed"
    cmd = [
        sys.executable,
        "-c",
        "import sys; from torch_irl.sweep.cli import main; sys.exit(main(sys.argv[1:]))",
        "sweep",
        str(sweep),
        "--cpus",
        "1",
    ]
    assert subprocess.run([*cmd, "--root", str(full_root)], capture_output=True).returncode == 0
    proc = subprocess.Popen(
        [*cmd, "--root", str(killed_root)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    state = killed_root / "tiny" / "state.json"
    deadline = time.monotonic() + 300
    while not (state.is_file() and json.loads(state.read_text())["seconds"]):
        assert proc.poll() is None and time.monotonic() < deadline, "no trial finished"
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    first = json.loads(state.read_text())["seconds"]
    assert 0 < len(first) < 4, "the sweep was not killed part-way"
    stamps = {n: (killed_root / "tiny" / n / "metrics.json").stat().st_mtime_ns for n in first}
    assert subprocess.run([*cmd, "--root", str(killed_root)], capture_output=True).returncode == 0
    for name, stamp in stamps.items():  # not run again
        assert (killed_root / "tiny" / name / "metrics.json").stat().st_mtime_ns == stamp
    a = json.loads((full_root / "tiny" / "sweep.json").read_text())
    b = json.loads((killed_root / "tiny" / "sweep.json").read_text())
    for ra, rb in zip(a["trials"], b["trials"], strict=True):
        assert {k: v for k, v in ra.items() if k != "seconds"} == {
            k: v for k, v in rb.items() if k != "seconds"
        }


@pytest.mark.parametrize(
    "content, message",
    [
        ({"base": str(BASE), "grids": {}}, r"grids: unknown key; did you mean 'grid'"),
        ({"base": str(BASE), "grid": {"trainer.lr": 0.1}}, r"grid\.trainer\.lr: expected a list"),
        (
            {"base": str(BASE), "grid": {"trainer.lr": []}},
            r"grid\.trainer\.lr: the list of values is empty",
        ),
        ({"base": str(BASE), "seeds": [[1]]}, r"seeds: expected a number of seeds"),
        ({"base": [str(BASE)]}, r"base: expected the base config file"),
        ({"base": "missing.yaml"}, r"base: no such config file"),
        (
            {"base": str(BASE), "zip": {"trainer.lr": [0.1, 0.2], "seed": [1]}},
            r"zip: the lists must have one length",
        ),
        (
            {"base": str(BASE), "grid": {"trainer.lr": [0.1, -1.0]}},
            r"trial trainer\.lr=-1\.0__seed=0: .*trainer\.lr: must be a positive number",
        ),
        (
            {"base": str(BASE), "grid": {"trainer.nope": [1]}},
            r"trial trainer\.nope=1__seed=0: .*trainer\.nope: unknown key",
        ),
    ],
)
def test_bad_sweep_files(tmp_path, content, message):
    import yaml

    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(content))
    with pytest.raises(SweepError, match=message):
        load_sweep(path).trials()
    assert not (tmp_path / "runs").exists()


def test_an_unreachable_cluster_is_a_clear_error(tmp_path):
    spec = load_sweep(_sweep_file(tmp_path, {}, seeds=1))
    if ray.is_initialized():
        ray.shutdown()
    with pytest.raises(SweepError, match=r"cannot connect to the Ray cluster at '127\.0\.0\.1:1'"):
        run_sweep(spec, root=tmp_path / "runs", address="127.0.0.1:1")


def test_the_sweep_reference_is_up_to_date():
    from torch_irl.sweep.spec import sweep_reference

    assert sweep_reference() in (ROOT / "docs" / "sweeps.md").read_text()


def test_the_shipped_sweeps_are_valid():
    for path in sorted((ROOT / "configs" / "sweeps").glob("*.yaml")):
        spec = load_sweep(path)
        trials = spec.trials()
        assert len(trials) == len(spec.points()) * len(spec.seeds)
        if spec.points() != [{}]:  # a sweep over a grid draws its figure (a bootstrap has none)
            assert spec.figure.x, path
