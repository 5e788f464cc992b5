"""The compiled MaxEnt step's products with the features (``_linear_reward``: r = Φw and
which rows of Φ have one nonzero entry; ``_update``: Φᵀg from those entries alone, or
from all of Φ) against NumPy, on the kernels themselves."""

from __future__ import annotations

import numpy as np
import pytest

from torch_irl import ops

pytestmark = pytest.mark.skipif(
    not ops.compiled.available(), reason="the compiled kernels need Numba"
)

S, F = 40, 9


def features(kind: str, rng: np.random.Generator) -> np.ndarray:
    """(S, F) features of a kind; every state's g is nonzero in the tests, so a row left
    out of Φᵀg shows wherever it lies."""
    values = rng.uniform(0.5, 2.0, size=S) * rng.choice([-1.0, 1.0], size=S)
    phi = np.zeros((S, F))
    phi[np.arange(S), rng.integers(0, F, size=S)] = values
    if kind == "one nonzero a row, zero rows, -0.0":
        phi[::7] = 0.0
        phi[5] = np.where(phi[5] == 0.0, -0.0, phi[5])
    elif kind == "a dense first row":
        phi[0] = rng.normal(size=F)
    elif kind == "a dense last row":
        phi[-1] = rng.normal(size=F)
    elif kind == "dense":
        phi = rng.normal(size=(S, F))
    return phi


def reward_and_gradient(phi: np.ndarray, w: np.ndarray, g: np.ndarray):
    from torch_irl.ops.compiled import dense

    allowed = np.ones((len(phi), 2), dtype=np.bool_)
    allowed[1, 0] = False
    r, reward = np.empty(len(phi)), np.empty((len(phi), 2))
    column = np.full(len(phi), -7, dtype=np.int64)
    finite, low, high, single = dense._linear_reward(
        phi, w, np.zeros(0), allowed, r, reward, column
    )
    # One Adam step (lr 0.1) on w with objective scale 1, no penalty, no clipping: the
    # gradient written is Φᵀg.
    n = len(w)
    grad_w, moments = np.zeros(n), (np.zeros(n), np.zeros(n))
    adam = np.array([0.1, 0.999, 0.001, 0.1 / 0.1, (1 - 0.999) ** 0.5, 1e-8, 0.0])
    empty = np.zeros(0)
    done, _, norm = dense._update(
        phi, column, single, w.copy(), empty, g, 0.0, np.array([1.0, 0, 0, 0]), adam,
        *moments, empty, empty, grad_w, empty,
    )  # fmt: skip
    return finite, (low, high), single, column, r, reward, allowed, done, norm, grad_w


@pytest.mark.parametrize(
    "kind",
    [
        "one nonzero a row",
        "one nonzero a row, zero rows, -0.0",
        "a dense first row",
        "a dense last row",
        "dense",
    ],
)
def test_the_products_against_numpy(kind):
    rng = np.random.default_rng(3)
    phi = features(kind, rng)
    w = rng.normal(size=F)
    g = rng.uniform(0.5, 1.5, size=S) * rng.choice([-1.0, 1.0], size=S)
    finite, (low, high), single, column, r, reward, allowed, done, norm, grad_w = (
        reward_and_gradient(phi, w, g)
    )
    assert finite and done
    np.testing.assert_allclose(r, phi @ w, rtol=1e-14, atol=1e-15)
    assert (low, high) == (r.min(), r.max())
    assert np.array_equal(reward, np.where(allowed, r[:, None], -np.inf))
    np.testing.assert_allclose(grad_w, phi.T @ g, rtol=1e-14, atol=1e-15)
    assert norm == pytest.approx(np.linalg.norm(phi.T @ g), rel=1e-14)
    one_each = kind.startswith("one nonzero")
    assert single is one_each
    if one_each:  # the column of each row's nonzero, −1 for a zero row
        nonzero = phi != 0.0
        expected = np.where(nonzero.any(1), nonzero.argmax(1), -1)
        assert np.array_equal(column, expected)


@pytest.mark.parametrize("first", ["one-hot", "dense"])
def test_equal_rows_of_features_get_equal_rewards(first):
    """Whichever row ends the count of nonzeros, it is summed as the rows below it: equal
    rows give equal rewards to the bit."""
    rng = np.random.default_rng(4)
    row = rng.normal(size=300)
    phi = np.tile(row, (6, 1))
    if first == "one-hot":
        phi = np.vstack([np.eye(300)[:3], phi])
    w = rng.normal(size=300)
    r = reward_and_gradient(phi, w, np.ones(len(phi)))[4]
    assert len(set(r[-6:].tolist())) == 1


def test_a_zero_rows_non_finite_gradient_declines_the_update():
    """0·g is NaN for g = ±inf or NaN, as in the dense product: the update then writes
    nothing, wherever the row lies."""
    rng = np.random.default_rng(5)
    phi = features("one nonzero a row, zero rows, -0.0", rng)
    g = rng.normal(size=S)
    g[7] = np.inf  # (row 7 of Φ is zero)
    assert not phi[7].any()
    *_, single, _, _, _, _, done, norm, grad_w = reward_and_gradient(phi, rng.normal(size=F), g)
    assert single and not done and np.isnan(norm)
    assert not grad_w.any()  # (nothing written)
