"""Floating-point tolerances for the tests, derived from the dtype and the size of the computation.

Why this module exists: which kernels run depends on the CPU. MKL (torch's BLAS) takes other code
paths on AMD than on Intel, ATen picks AVX-512, AVX2 or scalar kernels at start, OpenBLAS (numpy's
BLAS) picks per core type. These paths sum in other orders, block differently and use FMA or not, so
the last bits of a float32 / float64 result differ from one machine to the next. A tolerance is
therefore a bound on rounding error, never a number one CPU happened to produce.

The bound (Higham, "Accuracy and Stability of Numerical Algorithms", 2nd ed., Lemma 3.1 and
eq. 3.5): for ANY order of summation of n terms, with or without FMA,

    |fl(sum x_i) - sum x_i| <= gamma(n-1) * sum |x_i|,   gamma(n) = n u / (1 - n u),  u = eps / 2

and a dot product of length n has gamma(n) * sum |a_i b_i|. Two evaluations of the same quantity
(two kernel paths, or two code paths that group the same sums differently) therefore differ by at
most 2 gamma(n) * sum |x_i|. That worst case is what `reduction_atol` returns: it holds on every CPU
and needs no "safety factor" fitted to what was seen. Where a result goes through a function after
the reduction (softmax, a square root, an SVD), the tests propagate it through that function's
condition number, written out beside them (e.g. `softmax_rtol`).

Two kinds of assertion do not use these helpers, on purpose:
- bit-identity of the same code path on the same input (determinism: the same binary, the same
  shapes and the same kernel path in one process / on one machine give the same bits);
- physical tolerances (millimetres, degrees, a registration's accuracy against ground truth), which
  are statements about the algorithm, far above rounding (>= 1e-3 in the unit of the quantity).
`test/test_numerics.py` checks that no literal tolerance below that is left in the tests.
"""

from __future__ import annotations

import numpy as np
import torch

# Tolerances at or above this (in the quantity's own unit) are physical / algorithmic tolerances;
# below it, a tolerance is a statement about rounding and must come from this module.
PHYSICAL_TOLERANCE = 1e-3


def unit_roundoff(dtype) -> float:
    """u = eps / 2 of a NumPy or torch floating dtype (float32: 5.96e-8, float64: 1.11e-16)."""
    if isinstance(dtype, torch.dtype):
        return torch.finfo(dtype).eps / 2.0
    return float(np.finfo(dtype).eps) / 2.0


def gamma(n: int, dtype) -> float:
    """Higham's gamma_n = n u / (1 - n u): the relative error bound of n rounded operations."""
    nu = max(int(n), 1) * unit_roundoff(dtype)
    if nu >= 1.0:
        raise ValueError(f"gamma({n}) is unbounded in {dtype}: n u = {nu} >= 1")
    return nu / (1.0 - nu)


def reduction_atol(dtype, terms: int, magnitude: float = 1.0, depth: int = 1) -> float:
    """Largest difference between two evaluations (any summation order, FMA or not) of a result
    built from `depth` chained reductions of `terms` terms each, whose absolute terms sum to
    `magnitude` (e.g. |R| |p| for a rotated point, |a| |b| for a dot product of unit vectors: 1).
    """
    return 2.0 * gamma(depth * (int(terms) + 1), dtype) * float(magnitude)


def elementwise_rtol(dtype, ops: int = 1) -> float:
    """Relative difference of two results of the same `ops` correctly rounded elementwise
    operations (add, mul, div, sqrt) against another implementation of them (e.g. SIMD vs scalar):
    2 gamma(ops). Vectorised transcendental functions (exp, log, sin) are within a few ulp, not
    correctly rounded: count each as 4 operations (SLEEF / SVML document <= 1-4 ulp)."""
    return 2.0 * gamma(ops, dtype)


def softmax_rtol(dtype, logit_atol: float, terms: int) -> float:
    """Relative bound on a softmax output p_i = exp(z_i) / sum_j exp(z_j) when every logit may be
    off by `logit_atol`: the ratio moves by at most exp(2 logit_atol) - 1 (numerator and the
    largest term of the denominator in opposite directions), plus the rounding of exp (4 ulp), of
    the division and of the sum of `terms` terms."""
    return float(np.expm1(2.0 * logit_atol)) + gamma(terms + 6, dtype)
