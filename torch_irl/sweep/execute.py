"""Run a sweep's trials as Ray tasks: on this machine by default, on a cluster by address.

Each trial is an ordinary run directory ``<root>/<sweep>/<trial>/``, written by the same
``run`` as ``train.py``; a trial whose directory already holds a run is resumed (a finished
one is left untouched), so re-running a sweep skips what is done and continues what was
interrupted. A trial that fails is recorded with its error and the others go on.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from torch_irl.config import config_to_dict
from torch_irl.files import atomic_write_text
from torch_irl.sweep.spec import SweepError, SweepSpec, Trial, load_sweep
from torch_irl.sweep.summary import write_outputs

__all__ = ["RAY_MISSING", "load_state", "run_sweep"]

#: What to install when Ray is missing.
RAY_MISSING = "the sweep command needs Ray: pip install -e '.[ray]' (or pip install 'ray>=2.9')"


def _run_trial(config: dict[str, Any], source: str, run_dir: str, threads: int) -> dict[str, Any]:
    """One trial in a worker: train (or resume) into ``run_dir``; never raises."""
    import torch

    from torch_irl.config import parse_config
    from torch_irl.experiment.loop import run

    torch.set_num_threads(threads)
    try:
        import numba

        numba.set_num_threads(min(threads, int(getattr(numba.config, "NUMBA_NUM_THREADS", 1))))
    except ImportError:  # pragma: no cover - numba is a dependency
        pass
    start = time.perf_counter()
    path = Path(run_dir)
    finished = (path / "metrics.json").is_file()  # run() leaves a finished run untouched
    try:
        resume = (path / "config.yaml").is_file()
        run(parse_config(config, source=source), path, resume=resume)
    except Exception as err:  # recorded: one trial's failure does not stop the sweep
        return {"ok": False, "error": f"{type(err).__name__}: {err}", "skipped": False}
    return {"ok": True, "seconds": time.perf_counter() - start, "skipped": finished}


def _read_state(sweep_dir: Path) -> dict[str, Any]:
    path = sweep_dir / "state.json"
    if not path.is_file():
        raise SweepError(f"{sweep_dir}: not a sweep directory (no state.json)")
    state: dict[str, Any] = json.loads(path.read_text())
    return state


def load_state(sweep_dir: Path) -> tuple[SweepSpec, dict[str, str], dict[str, float]]:
    """(spec, errors, seconds) of a sweep directory, from its ``state.json``."""
    state = _read_state(sweep_dir)
    return load_sweep(state["source"]), dict(state["errors"]), dict(state["seconds"])


def _save_state(
    sweep_dir: Path, spec: SweepSpec, errors: dict[str, str], seconds: dict[str, float]
) -> None:
    state = {"source": str(Path(spec.source).resolve()), "errors": errors, "seconds": seconds}
    atomic_write_text(sweep_dir / "state.json", json.dumps(state, indent=1) + "\n")


def _check_reachable(address: str) -> None:
    """Refuse an address whose port does not answer within 5 s (Ray itself retries for
    minutes)."""
    import socket

    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise SweepError(f"--address {address!r}: expected auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as err:
        raise SweepError(f"cannot connect to the Ray cluster at {address!r}: {err}") from None


def _connect(address: str | None, n_cpus: int | None) -> Any:
    try:
        import ray
    except ImportError:
        raise SweepError(RAY_MISSING) from None
    if ray.is_initialized():
        return ray
    if address is not None:
        _check_reachable(address)
    try:
        if address is None:
            ray.init(
                num_cpus=n_cpus or os.cpu_count() or 1,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
            )
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as err:
        raise SweepError(f"cannot connect to the Ray cluster at {address!r}: {err}") from None
    return ray


def _eta(done: int, total: int, elapsed: float) -> str:
    if not done:
        return "ETA unknown"
    left = elapsed / done * (total - done)
    return f"ETA {int(left // 60)}m{int(left % 60):02d}s"


def run_sweep(
    spec: SweepSpec,
    *,
    root: Path = Path("runs"),
    address: str | None = None,
    n_cpus: int | None = None,
    threads: int = 1,
    announce: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run (or continue) every trial of a sweep; write its table and figure.

    Args:
        spec: the checked sweep file.
        root: the runs root: trials go to ``root/<sweep name>/<trial>/``.
        address: a Ray cluster (``auto``, ``HOST:PORT`` or ``ray://HOST:PORT``); None starts
            Ray on this machine. On a cluster, ``root`` must be storage every node shares.
        n_cpus: this machine's CPUs for a local Ray (default all): one trial per CPU.
        threads: torch and numba threads per trial.
        announce: one-line progress messages (None: silent).

    Returns:
        The content of ``sweep.json``; ``["failed"]`` counts the failed trials.

    Raises:
        SweepError: a bad trial config (nothing is run), Ray missing or unreachable.
    """
    say = announce or (lambda message: None)
    trials = spec.trials()  # every config checked before anything runs or is written
    ray = _connect(address, n_cpus)
    sweep_dir = root / spec.name
    sweep_dir.mkdir(parents=True, exist_ok=True)
    errors: dict[str, str] = {}  # a re-run tries failed trials again
    # Trial times of an earlier run (for the ETA); the sweep file itself is parsed already.
    earlier = (sweep_dir / "state.json").is_file()
    seconds: dict[str, float] = dict(_read_state(sweep_dir)["seconds"]) if earlier else {}
    _save_state(sweep_dir, spec, errors, seconds)
    remote = ray.remote(num_cpus=threads)(_run_trial)
    by_ref: dict[Any, Trial] = {}
    for t in trials:
        config = config_to_dict(t.config)
        ref = remote.remote(config, t.config.source, str((sweep_dir / t.name).resolve()), threads)
        by_ref[ref] = t
    slots = max(1, int(ray.cluster_resources().get("CPU", 1) // threads))
    say(f"sweep {spec.name}: {len(trials)} trials in {sweep_dir}, {slots} at a time")
    start = time.perf_counter()
    pending, done, failed = list(by_ref), 0, 0
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        t = by_ref[ready[0]]
        result = ray.get(ready[0])
        done += 1
        if result["ok"] and result["skipped"]:
            outcome = "already done"
        elif result["ok"]:
            seconds[t.name] = result["seconds"]
            outcome = f"done in {result['seconds']:.1f} s"
        else:
            failed += 1
            errors[t.name] = result["error"]
            outcome = f"FAILED: {result['error']}"
        _save_state(sweep_dir, spec, errors, seconds)
        write_outputs(spec, sweep_dir, trials, errors, seconds, figure=False)  # the tables so far
        running = min(len(pending), slots)
        say(
            f"[{done}/{len(trials)} finished, {failed} failed, {len(pending)} to go "
            f"({running} running), {_eta(done, len(trials), time.perf_counter() - start)}] "
            f"{t.name}: {outcome}"
        )
    table = write_outputs(spec, sweep_dir, trials, errors, seconds)
    table["failed"] = failed
    return table
