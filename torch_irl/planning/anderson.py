"""Anderson acceleration of a contraction's fixed-point iteration x ← T(x).

Plain iteration needs about log(tol)/log(γ) sweeps: 340 for γ = 0.95 at tol = 1e-6, 3,400
for γ = 0.995. Anderson acceleration (Anderson 1965; type II as in Walker & Ni 2011) mixes
the last m images instead of taking the newest: with residuals f_k = T(x_k) − x_k,

    x_{k+1} = T(x_k) − Σ_i c_i (T(x_{i+1}) − T(x_i)),
    c = argmin ‖f_k − Σ_i c_i (f_{i+1} − f_i)‖₂,

which for a linear map (the visitation and adjoint solves) is GMRES in disguise and for the
smooth soft Bellman operator converges at a similar rate. Only the mixing changes: every
iterate is still passed through T, and the stopping rule is applied to the plain step
‖T(x_k) − x_k‖, whose a-posteriori bound γ/(1 − γ)·‖T(x_k) − x_k‖ ≥ ‖T(x_k) − x*‖ holds for
any x_k; the returned point is T(x_k), so it has exactly the accuracy the rule states.

Safeguards: the history is cleared when the least-squares problem is ill-conditioned or when
the residual grows beyond twice its smallest value (the next step is then a plain one).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from torch_irl.ops import anderson_step
from torch_irl.planning.bellman import Stopping

__all__ = ["ANDERSON_MEMORY", "fixed_point"]

#: Iterates mixed by Anderson acceleration (the history length m).
ANDERSON_MEMORY = 5

Step = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, float, float]]


def fixed_point(
    step: Step,
    x: torch.Tensor,
    rule: Stopping,
    max_iters: int,
    *,
    accelerate: bool,
    memory: int = ANDERSON_MEMORY,
) -> tuple[torch.Tensor, int]:
    """Iterate ``step`` from ``x`` until ``rule`` stops it or ``max_iters`` sweeps.

    Args:
        step: (x, out) ↦ (T(x), ‖T(x) − x‖, ‖T(x)‖), the norms in the rule's norm; ``out``
            is a buffer for T(x) that it may use (or return a new tensor).
        x: the first iterate (not written to).
        rule: the stopping rule (``rule.converged`` says whether it was met).
        max_iters: most applications of T.
        accelerate: mix iterates by Anderson acceleration; ignored for γ = 1 (a rule
            without a known rate, which it estimates from plain steps).
        memory: the history length m.

    Returns:
        (the last T(x), applications of T).
    """
    # Buffers reused across sweeps: a fresh large tensor per sweep costs its page faults.
    images = [torch.empty_like(x.detach()) for _ in range(2)]
    if not (accelerate and rule.discount < 1):
        n = 0
        for n in range(1, max_iters + 1):
            x, delta, size = step(x, images[n % 2])
            if rule.observe(delta, size):
                break
        return x, n

    residuals = [torch.empty_like(x) for _ in range(2)]
    d_images = torch.empty(memory, *x.shape, dtype=x.dtype, device=x.device)
    d_residuals = torch.empty_like(d_images)
    gram = np.zeros((memory, memory))  # (the m × m least squares in float64 NumPy)
    state = np.array([0.0, 0.0, np.inf])  # rows in use, the next row, the smallest ‖f‖₂
    mixed = torch.empty_like(x)
    image, n = x, 0
    previous: tuple[torch.Tensor, torch.Tensor] | None = None  # (T(x_{k−1}), f_{k−1})
    for n in range(1, max_iters + 1):
        image, delta, size = step(x, images[n % 2])
        if rule.observe(delta, size):
            break
        residual = residuals[n % 2]
        _, x = anderson_step(
            image, x, previous, residual, d_images, d_residuals, gram, mixed, state
        )
        previous = (image, residual)
    return image, n
