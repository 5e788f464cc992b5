"""The exponential and the logarithm as loops a compiler vectorises, for the CPU kernels.

A soft Bellman backup spends most of its arithmetic on A exponentials and a logarithm per
state. Numba compiles ``np.exp`` and ``np.log`` to one call of the C library per element;
without a vector math library (Numba's PyPI build has none) those calls took about half
of a sweep's time (docs/performance.md). The functions here compute the same values from
arithmetic that LLVM turns into SIMD instructions, over whole buffers:

- :func:`exp_array`: ``out = exp(x)``, Cody-Waite range reduction x = k ln 2 + r with
  |r| ≤ ln 2 / 2 (k rounded by adding 1.5·2^52, or 1.5·2^23 in float32: the sum holds k
  in its low bits), a Taylor polynomial of e^r (degree 13 in float64, 7 in float32) and
  the scale 2^k written into the exponent bits, in one pass (the bits read and written
  through LLVM's bitcast, :func:`as_integer` and :func:`as_real`);
- :func:`log_array`: ``out = log(x)`` for positive normal x, the exponent bits taken out,
  the mantissa m brought into [√2/2, √2] and log m = 2 atanh((m − 1)/(m + 1)) as an odd
  series.

The results lie within 1.5 (exp) and 2.5 (log) units in the last place of the exact value
(``tests/ops/test_kernels.py`` checks 400,000 points of each against a float64 oracle).
``exp_array`` flushes results below exp(−708) (float64) or exp(−87) (float32), about
10⁻³⁰⁷ and 10⁻³⁸, to zero, exp(−∞) is 0 and exp(NaN) NaN; its arguments must lie below 709
(float64) or 88 (float32). ``log_array`` takes positive normal numbers only.
``log_array`` takes a scratch buffer of x's dtype and at least x's length (it holds bit
patterns), so that the kernels calling it allocate nothing per element: it runs in two
passes, the bits, then the series (in one pass, its chain of a division and ten
multiply-adds per element ran 1.5 times slower in float64). ``out`` may be
``x``, but should not be: the compiler vectorises a loop only after a run-time check that
its arrays do not overlap, and runs it scalar where they do.

These are Numba overloads: callable from compiled code only
(``torch_irl.ops.compiled.kernels``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from torch_irl.ops.compiled.runtime import numba

if numba is not None:
    from llvmlite import ir
    from numba.extending import intrinsic, overload

__all__ = ["exp_array", "log_array"]


def exp_array(x: Any, out: Any) -> None:  # pragma: no cover - compiled only
    """out[i] = exp(x[i]) for 1-D arrays of one float dtype."""
    raise TypeError("exp_array is compiled code: call it from a Numba kernel")


def log_array(x: Any, out: Any, scratch: Any) -> None:  # pragma: no cover - compiled only
    """out[i] = log(x[i]) for positive normal x[i], 1-D arrays of one float dtype."""
    raise TypeError("log_array is compiled code: call it from a Numba kernel")


@dataclass(frozen=True)
class _Format:
    """The constants of one float format."""

    float_type: Any  # np.float64 or np.float32
    int_type: Any  # the integer type of the same width
    mantissa_bits: int  # 52 or 23
    bias: int  # exponent bias, 1023 or 127
    sqrt2_bits: int  # the bit pattern of √2
    ln2_hi: float  # Cody-Waite split of ln 2: ln2_hi has trailing zero bits, so k·ln2_hi
    ln2_lo: float  # is exact for every exponent k that occurs
    exp_cut: float  # exp(x) for x below this is flushed to 0 (its result would be subnormal)
    exp_degree: int  # Taylor degree of e^r on |r| ≤ ln 2 / 2 (error below half an ulp)
    log_terms: int  # terms of the series 2 atanh(f) = 2 Σ f^(2j+1)/(2j+1), |f| ≤ 0.172


_FORMATS = (
    _Format(
        np.float64,
        np.int64,
        52,
        1023,
        0x3FF6A09E667F3BCD,
        6.93147180369123816490e-01,
        1.90821492927058770002e-10,
        -708.0,
        13,
        11,
    ),
    _Format(np.float32, np.int32, 23, 127, 0x3FB504F3, 0.693359375, -2.12194440e-4, -87.0, 7, 6),
)

if numba is not None:
    from numba import types

    # Contraction (fused multiply-add) only: reassociation would undo the exact split of
    # the argument reduction. NumPy's error model: no zero-division branch in the loops.
    _options: Any = {"fastmath": {"contract"}, "nogil": True, "error_model": "numpy"}

    _WIDTHS: dict[Any, Any] = {types.float64: types.int64, types.float32: types.int32}

    def _as_integer(typingctx: Any, x: Any) -> Any:
        # The bits of a float as the integer of its width (LLVM's bitcast: no instruction
        # of its own, and it vectorises).
        integer = _WIDTHS.get(x)
        if integer is None:
            return None

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.bitcast(args[0], ir.IntType(integer.bitwidth))

        return integer(x), codegen

    def _as_real(typingctx: Any, x: Any) -> Any:
        # The float whose bits are the integer x (int64 or int32).
        real = {v: k for k, v in _WIDTHS.items()}.get(x)
        if real is None:
            return None

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            width = ir.DoubleType() if real == types.float64 else ir.FloatType()
            return builder.bitcast(args[0], width)

        return real(x), codegen

    as_integer: Any = intrinsic(_as_integer)
    as_real: Any = intrinsic(_as_real)

    def _exp_impl(f: _Format) -> Any:
        real, integer = f.float_type, f.int_type
        cut, log2e = real(f.exp_cut), real(1.4426950408889634)
        shifter = real(1.5 * 2.0**f.mantissa_bits)
        shifter_bits = integer(np.array(shifter).view(integer))
        ln2_hi, ln2_lo = real(f.ln2_hi), real(f.ln2_lo)
        # 1/j! from the highest degree down, for Horner's rule.
        taylor = tuple(real(1 / math.factorial(j)) for j in range(f.exp_degree, -1, -1))
        bias, shift = integer(f.bias), integer(f.mantissa_bits)

        def impl(x: Any, out: Any) -> None:  # pragma: no cover
            for i in range(x.shape[0]):
                xi = max(x[i], cut)
                # k = x log₂e rounded to an integer by the addition of 1.5·2^m: k lies in
                # the low bits of the sum (no float-to-integer conversion, which AVX2 has
                # no vector instruction for in float64), and so does the scale 2^k's
                # exponent once the bias is added.
                shifted = xi * log2e + shifter
                k = shifted - shifter
                r = (xi - k * ln2_hi) - k * ln2_lo
                p = taylor[0]
                for c in taylor[1:]:
                    p = p * r + c
                scale = as_real(integer((as_integer(shifted) - shifter_bits + bias) << shift))
                # (0 below the cut, exp(−∞) included; NaN stays NaN.)
                out[i] = real(0) if x[i] < cut else p * scale

        return impl

    def _log_impl(f: _Format) -> Any:
        real, integer = f.float_type, f.int_type
        shift, bias = integer(f.mantissa_bits), integer(f.bias)
        fraction = integer((1 << f.mantissa_bits) - 1)
        one_bits, one, two = integer(f.bias << f.mantissa_bits), real(1.0), real(2.0)
        half_step, sqrt2 = integer(1 << f.mantissa_bits), integer(f.sqrt2_bits)
        ln2_hi, ln2_lo = real(f.ln2_hi), real(f.ln2_lo)
        # 1/(2j + 1) for j = terms−1 .. 1, for Horner's rule in f².
        odd = tuple(real(1 / (2 * j + 1)) for j in range(f.log_terms - 1, 0, -1))

        def impl(x: Any, out: Any, scratch: Any) -> None:  # pragma: no cover
            bits = scratch.view(integer)
            xb = x.view(integer)
            for i in range(x.shape[0]):
                # x = 2^e · m, m in [1, 2); then m in [√2/2, √2] by moving one factor 2.
                b = xb[i]
                e = (b >> shift) - bias
                m = (b & fraction) | one_bits
                high = m > sqrt2
                bits[i] = m - half_step if high else m
                out[i] = real(e + integer(1) if high else e)
            for i in range(x.shape[0]):
                m = scratch[i]
                f = (m - one) / (m + one)
                s = f * f
                p = odd[0]
                for c in odd[1:]:
                    p = p * s + c
                e = out[i]
                out[i] = e * ln2_hi + (two * f + (two * f * s * p + e * ln2_lo))

        return impl

    _EXP = {f.float_type: _exp_impl(f) for f in _FORMATS}
    _LOG = {f.float_type: _log_impl(f) for f in _FORMATS}

    def _pick(x: Any, impls: dict[Any, Any]) -> Any:
        if isinstance(x, types.Array) and x.dtype in (types.float64, types.float32):
            return impls[np.float64 if x.dtype == types.float64 else np.float32]
        return None

    @overload(exp_array, jit_options=_options)
    def _exp_overload(x: Any, out: Any) -> Any:
        return _pick(x, _EXP)

    @overload(log_array, jit_options=_options)
    def _log_overload(x: Any, out: Any, scratch: Any) -> Any:
        return _pick(x, _LOG)
