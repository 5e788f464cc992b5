"""Run logging: TensorBoard events and a progress bar.

Tags live in documented namespaces (docs/logging.md): ``train/``, ``irl/``, ``planner/``,
``path/``, ``time/`` from the trainers, ``eval/`` from the final evaluation, ``images/``,
``params/``, ``config`` and ``eval/skipped``.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = ["RunLogger"]


class RunLogger:
    """Scalars, images, histograms, text and hparams for one run.

    Args:
        log_dir: where the TensorBoard events go (None: no events).
        total_steps: the step budget, for the progress bar.
        start_step: the step a resumed run starts from (later events of the killed run are
            purged from TensorBoard's view).
        progress: show a progress bar (only when stderr is a terminal).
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
        if log_dir is not None:
            from torch.utils.tensorboard import SummaryWriter

            self.writer = SummaryWriter(str(log_dir), purge_step=start_step or None)
        self.bar: Any = None
        if progress and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total_steps, initial=start_step, unit="step", leave=False)

    def __call__(self, step: int, metrics: Mapping[str, float]) -> None:
        """Log a step's scalars (the trainer's ``logger`` callable)."""
        if self.writer is not None:
            for key, value in metrics.items():
                self.writer.add_scalar(key, value, step)
        if self.bar is not None:
            self.bar.n = step
            gap = metrics.get("irl/visitation_gap_linf")
            if gap is not None:
                self.bar.set_postfix(gap=f"{gap:.2e}", refresh=False)
            self.bar.refresh()

    def scalars(self, step: int, metrics: Mapping[str, float]) -> None:
        """Log scalars without touching the progress bar (e.g. ``eval/``)."""
        if self.writer is not None:
            for key, value in metrics.items():
                self.writer.add_scalar(key, value, step)

    def image(self, tag: str, image: np.ndarray, step: int) -> None:
        """Log an (H, W, 3) uint8 image."""
        if self.writer is not None:
            self.writer.add_image(tag, image, step, dataformats="HWC")

    def histograms(self, parameters: Iterable[tuple[str, torch.Tensor]], step: int) -> None:
        """Log a histogram of every named tensor (a trainer's ``named_parameters()``), as
        ``params/<name>``."""
        if self.writer is not None:
            for name, p in parameters:
                values = p.detach().cpu()
                try:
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
            self.writer.add_text(tag, text, step)

    def hparams(self, hparams: Mapping[str, Any], metrics: Mapping[str, float], step: int) -> None:
        """Log the flattened config as hparams with the final metrics.

        They go to the sub-run ``hparams`` (TensorBoard writes the metrics again as scalars
        there, which would duplicate the main run's tags).
        """
        if self.writer is not None:
            self.writer.add_hparams(
                dict(hparams), dict(metrics), run_name="hparams", global_step=step
            )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.writer is not None:
            self.writer.close()
