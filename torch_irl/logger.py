"""Run logging: TensorBoard events and a progress bar.

Tags live in documented namespaces (docs/logging.md): ``train/``, ``irl/``, ``planner/``,
``path/``, ``time/`` from the trainers, ``eval/`` from the final evaluation, ``images/``,
``params/``, ``config`` and ``eval/skipped``.

TensorBoard writes its events from a thread of its own; a failed write there (a full disk)
would print that thread's traceback and surface in the run only at the next event. The
logger silences the thread's report and raises the error from the call that meets it (at
the latest from :meth:`RunLogger.close`), as an ``OSError`` naming the events folder.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["RunLogger"]


#: Metrics shown in progress lines and on the bar, when a trainer logs them.
PROGRESS_KEYS = {
    "train/loss": "loss",
    "irl/visitation_gap_linf": "gap",
    "path/validation_log_loss": "hold-out loss",
    "train/episode_return": "return",
    "train/success_rate": "success",
}


class RunLogger:
    """Scalars, images, histograms, text and hparams for one run.

    Progress: a bar on a terminal (stderr); otherwise (a log file, CI) a line on stdout
    about every twentieth of the run: ``step 25/300  loss 0.123  gap 1.2e-02  3.1 s``.

    Args:
        log_dir: where the TensorBoard events go (None: no events).
        total_steps: the step budget, for the progress bar.
        start_step: the step a resumed run starts from (later events of the killed run are
            purged from TensorBoard's view).
        progress: show progress (a bar or lines, as above).
    """

    def __init__(
        self,
        log_dir: Path | None,
        *,
        total_steps: int,
        start_step: int = 0,
        progress: bool = True,
    ) -> None:
        self.writer: Any = None
        self.bar: Any = None
        self.log_dir = log_dir
        self._hook: _QuietWriterThreads | None = None
        if log_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            self._hook = _QuietWriterThreads.install()
            try:
                with self._naming_errors():
                    self.writer = SummaryWriter(str(log_dir), purge_step=start_step or None)
            except BaseException:
                self.close()
                raise
        self.total = total_steps
        self.every = 0  # progress lines every this many steps (0: none)
        self.started = time.perf_counter()
        if progress and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total_steps, initial=start_step, unit="step", leave=False)
        elif progress:
            self.every = max(1, -(-total_steps // 20))

    def __call__(self, step: int, metrics: Mapping[str, float]) -> None:
        """Log a step's scalars (the trainer's ``logger`` callable)."""
        self.scalars(step, metrics)
        shown = {name: metrics[key] for key, name in PROGRESS_KEYS.items() if key in metrics}
        if self.bar is not None:
            self.bar.n = step
            self.bar.set_postfix({k: f"{v:.3g}" for k, v in shown.items()}, refresh=False)
            self.bar.refresh()
        elif self.every and (step % self.every == 0 or step == self.total):
            values = "  ".join(f"{k} {v:.4g}" for k, v in shown.items())
            elapsed = time.perf_counter() - self.started
            print(f"step {step}/{self.total}  {values}  {elapsed:.1f} s", flush=True)

    def scalars(self, step: int, metrics: Mapping[str, float]) -> None:
        """Log scalars without touching the progress bar (e.g. ``eval/``)."""
        if self.writer is not None:
            with self._naming_errors():
                for key, value in metrics.items():
                    self.writer.add_scalar(key, value, step)

    def image(self, tag: str, image: np.ndarray, step: int) -> None:
        """Log an (H, W, 3) uint8 image."""
        if self.writer is not None:
            with self._naming_errors():
                self.writer.add_image(tag, image, step, dataformats="HWC")

    def histograms(self, parameters: Iterable[tuple[str, torch.Tensor]], step: int) -> None:
        """Log a histogram of every named tensor (a trainer's ``named_parameters()``), as
        ``params/<name>``."""
        if self.writer is not None:
            for name, p in parameters:
                values = p.detach().cpu()
                try:
                    with self._naming_errors():
                        self.writer.add_histogram(f"params/{name}", values, step)
                except ValueError:  # TensorBoard cannot bin non-finite or ~1e28 values
                    warnings.warn(
                        f"params/{name}: no histogram at step {step} (values span "
                        f"{float(values.min()):.3g} to {float(values.max()):.3g})",
                        RuntimeWarning,
                        stacklevel=2,
                    )

    def text(self, tag: str, text: str, step: int = 0) -> None:
        if self.writer is not None:
            with self._naming_errors():
                self.writer.add_text(tag, text, step)

    def hparams(self, hparams: Mapping[str, Any], metrics: Mapping[str, float], step: int) -> None:
        """Log the flattened config as hparams with the final metrics.

        Only the HParams summary is written, into the run itself, whose scalars already hold
        the metrics (``add_hparams`` would write every metric again in a sub-run, listing
        each run twice).
        """
        if self.writer is not None:
            from torch.utils.tensorboard.summary import hparams as summarise

            with self._naming_errors():
                for summary in summarise(dict(hparams), dict(metrics)):
                    self.writer.file_writer.add_summary(summary, step)

    def close(self) -> None:
        """Write the pending events and close.

        Raises:
            OSError: the events could not be written (e.g. a full disk), naming the folder.
        """
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        writer, self.writer = self.writer, None
        try:
            if writer is not None:
                with self._naming_errors():
                    try:
                        writer.flush()  # raises what the writing thread met
                    finally:
                        writer.close()
        finally:
            if self._hook is not None:
                self._hook.remove()
                self._hook = None

    @contextlib.contextmanager
    def _naming_errors(self) -> Iterator[None]:
        """Give an ``OSError`` of the event files the events folder as its file name."""
        try:
            yield
        except OSError as err:
            if err.filename is not None or err.errno is None:
                raise
            raise OSError(err.errno, err.strerror, str(self.log_dir)) from None


class _QuietWriterThreads:
    """A ``threading.excepthook`` that drops the report of TensorBoard's writing thread (the
    writer raises the same error in the logging thread) and passes any other on."""

    def __init__(self, thread_type: type, previous: Callable[[Any], object]) -> None:
        self.thread_type = thread_type
        self.previous = previous

    def __call__(self, args: Any) -> None:
        if not (isinstance(args.thread, self.thread_type) and issubclass(args.exc_type, Exception)):
            self.previous(args)

    @classmethod
    def install(cls) -> _QuietWriterThreads | None:
        """Install one over the current hook; None where this TensorBoard has no such
        thread (its tracebacks then stay)."""
        try:
            from tensorboard.summary.writer.event_file_writer import _AsyncWriterThread
        except ImportError:  # pragma: no cover - another TensorBoard layout
            return None
        hook = cls(_AsyncWriterThread, threading.excepthook)
        threading.excepthook = hook
        return hook

    def remove(self) -> None:
        """Put the previous hook back, unless another was installed over this one since."""
        if threading.excepthook is self:
            threading.excepthook = self.previous
