"""Sweeps refuse what they cannot do, in one line, before anything runs: names that would
leave the runs root, grids too large to expand, grids over whole sections, a --root that is
a file, more threads per trial than any node has CPUs, an --address where no Ray answers, a
second sweep into a directory in use; ``--summarise`` refuses unreadable or edited state and
says when the figure's metric does not exist. One regression test per case.

The first part needs no Ray (the checks come before Ray starts, and ``--summarise`` reads
files only): its sweep directories are written here, trial by trial, as a sweep leaves them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import yaml

from torch_irl.experiment.rundir import RunDirectoryError, RunLock
from torch_irl.sweep import SweepError, load_sweep, run_sweep, summarise
from torch_irl.sweep.cli import sweep_main
from torch_irl.sweep.spec import MAX_TRIALS, trials_hash

ROOT = Path(__file__).resolve().parents[2]
BASE = ROOT / "configs" / "gridworld_maxent.yaml"
TINY = [
    "trainer.max_steps=2",
    "expert.n_demos=10",
    "evaluation.n_episodes=10",
    "logging.tensorboard=false",
    "logging.progress=false",
]


def _sweep_file(tmp_path: Path, grid: dict, **extra) -> Path:
    data = {"base": str(BASE), "grid": grid, "seeds": 2, "set": TINY, **extra}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _finished_sweep(tmp_path: Path, **extra) -> tuple[Path, Path, dict[str, float]]:
    """A sweep directory as a finished sweep leaves it (state.json, one metrics.json per
    trial); returns (sweep file, sweep directory, each trial's eval/evd)."""
    path = _sweep_file(tmp_path, {"trainer.lr": [0.05, 0.2]}, **extra)
    trials = load_sweep(path).trials()
    sweep_dir = tmp_path / "runs" / "tiny"
    evd = {}
    for i, t in enumerate(trials):
        (sweep_dir / t.name).mkdir(parents=True)
        evd[t.name] = 0.5 + i
        metrics = {"eval/evd": evd[t.name], "eval/success_rate": 1.0, "steps": 2}
        (sweep_dir / t.name / "metrics.json").write_text(json.dumps(metrics))
    state = {
        "source": str(path.resolve()),
        "spec_hash": trials_hash(trials),
        "errors": {},
        "seconds": {},
    }
    (sweep_dir / "state.json").write_text(json.dumps(state))
    return path, sweep_dir, evd


def _cli_error(capsys, *argv: str) -> str:
    """Run ``torch-irl sweep ARGV``; it must exit 2 with one line on stderr."""
    assert sweep_main(list(argv)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "Traceback" not in err, err
    return err


# ------------------------------------------------------------- names and paths
@pytest.mark.parametrize("name", ["..", ".", "a/b", "", "../escape"])
def test_a_sweep_name_must_be_a_plain_name(tmp_path, name):
    path = _sweep_file(tmp_path, {"trainer.lr": [0.1]}, name=name)
    with pytest.raises(SweepError, match=r"name: a plain name"):
        load_sweep(path)


def test_every_path_a_sweep_writes_is_inside_its_directory(tmp_path):
    # A spec built in Python (not read from a file) with a name that leaves the root.
    spec = load_sweep(_sweep_file(tmp_path, {"trainer.lr": [0.1]}, seeds=1))
    root = tmp_path / "root" / "runs"
    root.mkdir(parents=True)
    for name in ("..", "../../x", "."):
        with pytest.raises(SweepError, match=r"not a plain name; it would leave"):
            run_sweep(dataclasses.replace(spec, name=name), root=root)
    assert sorted(p.name for p in (tmp_path / "root").iterdir()) == ["runs"]
    assert list(root.iterdir()) == []


def test_a_root_that_is_a_file_is_one_line_exit_2(tmp_path, capsys):
    path = _sweep_file(tmp_path, {"trainer.lr": [0.1]}, seeds=1)
    afile = tmp_path / "afile"
    afile.write_text("not a directory")
    for root in (afile, afile / "below"):
        err = _cli_error(capsys, str(path), "--root", str(root))
        assert f"{afile} is not a directory" in err
    assert afile.read_text() == "not a directory"


# ------------------------------------------------------------------- the grid
def test_a_grid_is_counted_before_it_is_expanded(tmp_path):
    # 73 × 137 = 10,001 trials: one over the limit (a count by hand).
    grid = {"trainer.lr": [0.01 * (i + 1) for i in range(73)], "seed": list(range(137))}
    path = _sweep_file(tmp_path, grid, seeds=1)
    assert MAX_TRIALS + 1 == 73 * 137
    with pytest.raises(SweepError) as info:
        load_sweep(path)
    message = str(info.value)
    assert "10,001 trials, more than the 10,000" in message
    assert "trainer.lr (73) × seed (137) × seeds (1)" in message
    # 100 × 100 = 10,000 is allowed (only counted here, not expanded).
    grid = {"trainer.lr": [0.01 * (i + 1) for i in range(100)], "seed": list(range(100))}
    assert len(load_sweep(_sweep_file(tmp_path, grid, seeds=1)).points()) == 10_000


def test_a_ten_million_trial_grid_is_refused_at_once(tmp_path, capsys):
    grid = {f"k{i}": list(range(10)) for i in range(7)}  # 10⁷ points, never built
    err = _cli_error(capsys, str(_sweep_file(tmp_path, grid, seeds=1)))
    assert "10,000,000 trials" in err and "k0 (10) × k1 (10)" in err


def test_many_seeds_are_counted_too(tmp_path):
    with pytest.raises(SweepError, match=r"seeds: 100,000,000 seeds, more than the 10,000"):
        load_sweep(_sweep_file(tmp_path, {"trainer.lr": [0.1]}, seeds=100_000_000))
    grid = {"trainer.lr": [0.1, 0.2, 0.3]}
    with pytest.raises(SweepError, match=r"12,000 trials.*trainer\.lr \(3\) × seeds \(4000\)"):
        load_sweep(_sweep_file(tmp_path, grid, seeds=4000))


@pytest.mark.parametrize("where", ["grid", "zip"])
def test_a_grid_over_a_whole_section_is_refused_before_anything_runs(tmp_path, where):
    sections = [{"name": "maxent", "lr": 0.1}, {"name": "maxent", "lr": 0.2}]
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({"base": str(BASE), where: {"trainer": sections}}))
    with pytest.raises(SweepError, match=rf"{where}\.trainer: .* is a mapping: a swept key"):
        load_sweep(path)
    assert not (tmp_path / "runs").exists()
    # Its keys, swept one by one, are fine.
    path.write_text(yaml.safe_dump({"base": str(BASE), where: {"trainer.lr": [0.1, 0.2]}}))
    assert len(load_sweep(path).trials()) == 2


# ------------------------------------------------------------------- --summarise
def test_summarise_tables_the_trials_as_they_were_run(tmp_path, capsys):
    _, sweep_dir, evd = _finished_sweep(tmp_path)
    table = summarise(sweep_dir)
    for entry in table["summary"]:
        values = [v for n, v in evd.items() if n.startswith(f"trainer.lr={entry['trainer.lr']}_")]
        assert entry["eval/evd"]["mean"] == pytest.approx(np.mean(values))
        assert entry["eval/evd"]["se"] == pytest.approx(np.std(values, ddof=1) / math.sqrt(2))
    assert sweep_main(["--summarise", str(sweep_dir)]) == 0
    # A state written before the hash was recorded is read as before.
    state = json.loads((sweep_dir / "state.json").read_text())
    del state["spec_hash"]
    (sweep_dir / "state.json").write_text(json.dumps(state))
    assert summarise(sweep_dir)["summary"] == table["summary"]


@pytest.mark.parametrize(
    "edit",
    [
        lambda d: {**d, "grid": {"trainer.lr": [0.05, 0.3]}},
        lambda d: {**d, "seeds": 3},
        lambda d: {**d, "set": [*d["set"], "trainer.l2=0.1"]},
    ],
)
def test_summarise_refuses_a_sweep_file_edited_since_the_sweep_ran(tmp_path, capsys, edit):
    path, sweep_dir, _ = _finished_sweep(tmp_path)
    before = (sweep_dir / "state.json").read_text()
    path.write_text(yaml.safe_dump(edit(yaml.safe_load(path.read_text()))))
    err = _cli_error(capsys, "--summarise", str(sweep_dir))
    assert "has changed since this sweep ran" in err and str(path.resolve()) in err
    assert not (sweep_dir / "sweep.json").exists()
    assert (sweep_dir / "state.json").read_text() == before


def test_summarise_follows_an_edited_figure(tmp_path):
    path, sweep_dir, _ = _finished_sweep(tmp_path)
    data = yaml.safe_load(path.read_text())
    path.write_text(yaml.safe_dump({**data, "figure": {"metric": "eval/success_rate"}}))
    summarise(sweep_dir)  # the figure is not part of what the trials ran
    assert (sweep_dir / "sweep.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    "content, message",
    [
        ('{"source": "x", "err', r"state\.json: not a readable sweep state"),
        ("", r"state\.json: not a readable sweep state"),
        ("[]", r"state\.json: not a sweep state: expected a JSON object, got list"),
        ('{"errors": {}, "seconds": {}}', r"not a sweep state: source"),
        ('{"source": "SOURCE"}', r"not a sweep state: errors"),
        ('{"source": "SOURCE", "errors": {}, "seconds": []}', r"not a sweep state: seconds"),
        ('{"source": "SOURCE", "errors": {"t": 1}, "seconds": {}}', r"not a sweep state"),
        (b"\xff\xfe".decode("latin-1"), r"not a readable sweep state"),
    ],
)
def test_summarise_on_a_broken_state_is_one_line_exit_2(tmp_path, capsys, content, message):
    path, sweep_dir, _ = _finished_sweep(tmp_path)
    (sweep_dir / "state.json").write_text(content.replace("SOURCE", str(path)), "latin-1")
    err = _cli_error(capsys, "--summarise", str(sweep_dir))
    assert re.search(message, err), err


@pytest.mark.parametrize("content", ['{"eval/evd": 0.', "[1, 2]", "", "null"])
def test_summarise_on_a_broken_trial_metrics_file_is_one_line_exit_2(tmp_path, capsys, content):
    _, sweep_dir, evd = _finished_sweep(tmp_path)
    trial = next(iter(evd))
    (sweep_dir / trial / "metrics.json").write_text(content)
    err = _cli_error(capsys, "--summarise", str(sweep_dir))
    assert f"{sweep_dir / trial / 'metrics.json'}: not a" in err


def test_summarise_of_a_directory_without_a_sweep(tmp_path, capsys):
    err = _cli_error(capsys, "--summarise", str(tmp_path))
    assert "not a sweep directory (no state.json)" in err


def test_a_figure_metric_no_trial_has_is_said_with_the_metrics_that_exist(tmp_path):
    _, sweep_dir, _ = _finished_sweep(tmp_path, figure={"metric": "eval/evd_typo"})
    said: list[str] = []
    summarise(sweep_dir, announce=said.append)
    assert not (sweep_dir / "sweep.png").exists()
    assert len(said) == 1 and "no finished trial has the metric 'eval/evd_typo'" in said[0]
    assert said[0].endswith("the metrics are eval/evd, eval/success_rate, steps")
    # A metric that exists draws, and says nothing.
    (tmp_path / "ok").mkdir()
    _, sweep_dir, _ = _finished_sweep(tmp_path / "ok", figure={"metric": "eval/evd"})
    said.clear()
    summarise(sweep_dir, announce=said.append)
    assert said == [] and (sweep_dir / "sweep.png").is_file()


# ---------------------------------------------------------------- with Ray
ray = pytest.importorskip("ray", reason="Ray is not installed (pip install -e '.[ray]')")
# Under pytest-xdist (make test), the tests of a local Ray cluster share one worker.
pytestmark = pytest.mark.xdist_group("ray")


@pytest.fixture(scope="module")
def local_ray():
    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_more_threads_than_any_node_has_cpus_is_refused(local_ray, tmp_path, capsys):
    path = _sweep_file(tmp_path, {"trainer.lr": [0.1]}, seeds=1)
    with pytest.raises(SweepError, match=r"--threads 3: .* the largest node has 2, so no trial"):
        run_sweep(load_sweep(path), root=tmp_path / "runs", threads=3)
    err = _cli_error(capsys, str(path), "--root", str(tmp_path / "runs"), "--threads", "8")
    assert "give --threads 2 or fewer" in err
    assert not (tmp_path / "runs").exists()


def test_a_sweep_holds_its_directory_says_how_it_goes_and_records_a_failing_trial(
    local_ray, tmp_path
):
    # (the tests' one sweep run on Ray in the default tier: lr 1e7 diverges, the other
    # trial finishes; the slow tier runs whole sweeps end to end)
    spec = load_sweep(_sweep_file(tmp_path, {"trainer.lr": [0.1, 1.0e7]}, seeds=1))
    sweep_dir = tmp_path / "runs" / "tiny"
    said: list[str] = []
    refusals: list[str] = []

    def announce(message: str) -> None:
        said.append(message)
        if not refusals:  # while the sweep runs, its directory is locked by this process
            try:
                with RunLock(sweep_dir):
                    refusals.append("not locked")
            except RunDirectoryError as err:
                refusals.append(str(err))

    table = run_sweep(spec, root=tmp_path / "runs", announce=announce, progress_every=0.05)
    status = {r["trainer.lr"]: r for r in table["trials"]}
    assert status[0.1]["status"] == "done"
    assert status[1.0e7]["status"] == "failed" and "TrainingDiverged" in status[1.0e7]["error"]
    assert table["failed"] == 1
    assert refusals and f"in use by process {os.getpid()}" in refusals[0]
    first = next(i for i, m in enumerate(said) if "done in" in m or "FAILED" in m)
    assert any(m.endswith("running") and "[0/2 finished" in m for m in said[:first])
    assert any("1 failed" in m and "FAILED: " in m and "TrainingDiverged" in m for m in said)
    with RunLock(sweep_dir):  # released at the end
        pass


def test_a_second_sweep_into_a_directory_in_use_is_refused_naming_the_holder(
    local_ray, tmp_path, capsys
):
    path = _sweep_file(tmp_path, {"trainer.lr": [0.1]}, seeds=1)
    sweep_dir = tmp_path / "runs" / "tiny"
    sweep_dir.mkdir(parents=True)
    hold = (
        "import sys, time; from pathlib import Path; "
        "from torch_irl.experiment.rundir import RunLock; "
        "lock = RunLock(Path(sys.argv[1])); lock.__enter__(); print('held', flush=True); "
        "time.sleep(300)"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", hold, str(sweep_dir)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        err = _cli_error(capsys, str(path), "--root", str(tmp_path / "runs"))
        assert f"sweep directory {sweep_dir} is in use by process {holder.pid}" in err
        assert "another --root" in err
        assert sorted(p.name for p in sweep_dir.iterdir()) == [".lock"]  # nothing ran
    finally:
        holder.kill()
        holder.wait()


def test_an_address_where_no_ray_answers_fails_within_the_timeout(tmp_path, monkeypatch):
    if ray.is_initialized():
        ray.shutdown()
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(16)
    port = server.getsockname()[1]

    def answer() -> None:  # an HTTP server, say: it answers, but not as Ray
        while True:
            try:
                conn, _ = server.accept()
            except OSError:
                return
            conn.sendall(b"HTTP/1.0 400 Bad Request\r\n\r\n")
            conn.close()

    threading.Thread(target=answer, daemon=True).start()
    monkeypatch.setattr("torch_irl.sweep.execute.CONNECT_TIMEOUT_S", 2.0)
    spec = load_sweep(_sweep_file(tmp_path, {"trainer.lr": [0.1]}, seeds=1))
    try:
        with pytest.raises(SweepError) as info:
            run_sweep(spec, root=tmp_path / "runs", address=f"127.0.0.1:{port}")
    finally:
        server.close()
    message = str(info.value)
    assert message.startswith(f"cannot connect to the Ray cluster at '127.0.0.1:{port}'")
    assert "no Ray answered within 2 s" in message
    assert "\n" not in message and not ray.is_initialized()
    assert not (tmp_path / "runs").exists()
