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


def eigenvector_atol(dtype, n: int, norm: float, gap: float, entry_atol: float = 0.0) -> float:
    """Bound on ||v_hat - v||_2 of a unit eigenvector (sign fixed) of a symmetric n x n matrix A,
    ||A||_2 = `norm`, whose eigenvalue is `gap` away from the others, when A's entries are off by
    up to `entry_atol` before the solve. LAPACK's syevd (Householder tridiagonalisation) is
    backward stable: exact for A + E, ||E||_2 <= gamma(n^2) ||A||_2 (Higham ch. 19; LAPACK Users'
    Guide 4.7: angle <= p(n) eps ||A|| / gap); Davis-Kahan sin(theta) <= ||E + dA|| / (gap - ||E||),
    so 2 ||E + dA|| / gap while that is small (||dA||_2 <= n entry_atol)."""
    return 2.0 * (gamma(n * n, dtype) * float(norm) + n * float(entry_atol)) / float(gap)


def quaternion_rotation_atol(dtype, q_atol: float = 0.0) -> float:
    """Entrywise error of dipr_ros.core.geometry.quaternion_to_rotation(q) against the exact
    rotation of the exact unit quaternion, q within `q_atol` (2-norm) of it: |dR/dq| <= 4 on the
    unit sphere; the normalisation (4-term norm, sqrt, division) gamma(6); each entry such as
    1 - 2 (y y + z z) three roundings of terms summing to <= 3."""
    return 4.0 * (float(q_atol) + gamma(6, dtype)) + 3.0 * gamma(3, dtype)


def quaternion_round_trip_atol(dtype, rotation_atol: float) -> float:
    """Entrywise bound on quaternion_to_rotation(rotation_to_quaternion(R)) - R (how a pose goes
    through a TUM line, a PoseStamped or a TF), R within `rotation_atol` of a rotation entrywise
    (e.g. quaternion_rotation_atol for an R built from a quaternion). The quaternion is the
    eigenvector of the 4x4 Bar-Itzhack matrix K(R) / 3 (||.||_2 = 1, eigengap 4/3), each entry
    3 terms of R over 3: two additions and the division, gamma(3), plus rotation_atol."""
    q_atol = eigenvector_atol(dtype, 4, 1.0, 4.0 / 3.0, gamma(3, dtype) + float(rotation_atol))
    return quaternion_rotation_atol(dtype, q_atol) + float(rotation_atol)


def kabsch_rotation_atol(dtype, norm: float, gap: float, entry_atol: float = 0.0) -> float:
    """Entrywise bound on the rotation R = V diag(1, 1, d) U^T of the SVD H = U S V^T of a 3x3
    cross-covariance (Kabsch / weighted Procrustes), d = sign det(V U^T), when H's entries are off
    by up to `entry_atol` before the SVD; ||H||_2 = `norm`, `gap` = s2 + d s3 (its two smallest
    signed singular values). LAPACK's gesdd is backward stable: exact for H + E, ||E||_2 <=
    gamma(n^2) ||H||_2, U and V orthonormal to gamma(n^2) (LAPACK Users' Guide 4.9); the rotation
    factor moves by at most 2 ||dH||_F / gap (R.-C. Li's polar-factor bound, the two smallest
    signed singular values for the special orthogonal one); plus the 3-term products V D U^T."""
    dH = gamma(9, dtype) * float(norm) + 3.0 * float(entry_atol)
    return 2.0 * dH / float(gap) + 2.0 * gamma(9, dtype) + 2.0 * gamma(3, dtype)


def rodrigues_rotation_atol(dtype) -> float:
    """Entrywise error of a Rodrigues rotation I + sin(a) K + (1 - cos(a)) K K (conftest's
    axis_angle_rotation) against the exact rotation about the exact unit axis by the same angle:
    the normalised axis is off by <= gamma(6) in norm, which moves an entry by <= 5 times that;
    then <= 8 roundings (sin, cos 4 ulp; the 3-term K K) of terms summing to <= 4."""
    return 5.0 * gamma(6, dtype) + 4.0 * gamma(8, dtype)


def rotation_angle_atol_deg(dtype, entry_atol: float, angle_deg: float = 0.0) -> float:
    """Bound (degrees) on dipr_ros.core.geometry.relative_rotation_error(T_est, T_gt) against the
    exact angle between the exact rotations that the two are within `entry_atol` of (entrywise),
    `angle_deg` that angle as the test states it. R = R_est^T R_gt: 6 entry_atol + gamma(3) per
    entry (3-term products); cos = (trace - 1) / 2 and sin = |skew part| / 2 move by <= 1.5 and
    sqrt(3) times that (plus gamma(5) of their own sums), atan2 of the unit (sin, cos) by <= |dsin| +
    |dcos| (and 4 ulp); the degrees -> radians conversion of the stated angle gamma(2)."""
    e = 6.0 * float(entry_atol) + gamma(3, dtype)
    rad = (1.5 + np.sqrt(3.0)) * e + 2.0 * gamma(5, dtype) + elementwise_rtol(dtype, 4) * np.pi
    return float(np.degrees(rad)) + 2.0 * gamma(2, dtype) * abs(float(angle_deg))


def first_order_atol(f, x, x_atol, h: float = 1e-6) -> np.ndarray:
    """Entrywise first-order bound |df/dx| @ x_atol on how far f(x) (a float64 function of an
    array) moves when each entry of x is off by up to x_atol (scalar or x's shape): the Jacobian by
    central differences of step h (its own truncation and rounding are relative 1e-12 and 1e-10
    of the Jacobian for smooth f of O(1) curvature, far inside the bound's use)."""
    x = np.asarray(x, np.float64)
    cols = []
    for k in range(x.size):
        e = np.zeros(x.size)
        e[k] = h
        hi, lo = f((x.reshape(-1) + e).reshape(x.shape)), f((x.reshape(-1) - e).reshape(x.shape))
        cols.append((np.ravel(hi) - np.ravel(lo)) / (2.0 * h))
    J = np.abs(np.stack(cols, axis=1))
    return (J @ np.broadcast_to(np.asarray(x_atol, np.float64), x.shape).reshape(-1)).reshape(np.shape(f(x)))


def jacobi_eigh3_atol(dtype=np.float64) -> float:
    """Relative backward error of dipr_ros.core.ops.jacobi_eigh3 (the normals' 3x3 eigensolver):
    at most 32 sweeps of 3 rotations, each rounding a and vecs by gamma(6) (two products and a sum;
    c and s from a square root and a division): exact for m + E, ||E|| <= gamma(6 * 96) ||m||_F,
    and its eigenvectors orthonormal to gamma(6 * 96)."""
    return gamma(6 * 3 * 32, dtype)


def weighted_fit_atol(
    src, ref, w=None, dtype=np.float64, data_atol=0.0, truth_atol=0.0, t=None, eps=0.0, centred=True
) -> tuple[float, float]:
    """(rotation, translation) entrywise bounds of a weighted rigid fit of the correspondences
    src -> ref, (N, 3) or (B, N, 3), computed in `dtype`, against the exact weighted optimum:
    src and ref within `data_atol` of data that the truth fits exactly (0: the data themselves),
    the truth's rotation within `truth_atol` of an exact rotation, `t` its translation(s).

    H from N-term sums: centred (geometry.weighted_procrustes: sum w (s - s_c)(r - r_c)^T, terms
    rounded 3 times: gamma(N + 3) sum w |s - s_c| |r - r_c|) or not (lgr.patch_hypotheses:
    sum w s r^T / W - s_c r_c^T, which cancels: 3 gamma(N + 4) max|s| max|r|); plus the data's
    and the truth's errors (H = C R^T); the rotation from kabsch_rotation_atol. t = r_c - R s_c:
    weights normalised by W + eps scale the centroids by W / (W + eps) (within gamma(N)), the
    centroids are N-term sums, R's error times |s_c|_1, and the 3-term product."""
    src, ref = np.asarray(src, np.float64), np.asarray(ref, np.float64)
    if src.ndim == 2:
        src, ref = src[None], ref[None]
        w = None if w is None else np.asarray(w, np.float64)[None]
        t = None if t is None else np.asarray(t, np.float64)[None]
    rot, trans = 0.0, 0.0
    for b in range(len(src)):
        s, r = src[b], ref[b]
        wb = np.ones(len(s)) if w is None else np.clip(w[b], 0.0, None)
        n, W = len(s), float(wb.sum())
        wn = wb / W
        sc, rc = wn @ s, wn @ r
        a, c = np.abs(s - sc), np.abs(r - rc)
        sv = np.linalg.svd((wn[:, None] * (s - sc)).T @ (r - rc), compute_uv=False)
        d = np.sign(np.linalg.det((wn[:, None] * (s - sc)).T @ (r - rc)))
        if centred:
            e = gamma(n + 3, dtype) * float(((wn[:, None] * a).T @ c).max())
        else:
            e = 3.0 * gamma(n + 4, dtype) * float(np.abs(s).max() * np.abs(r).max())
        e += data_atol * float((wn @ a).max() + (wn @ c).max()) + 3.0 * truth_atol * float(sv[0])
        rot_b = kabsch_rotation_atol(dtype, sv[0], sv[1] + d * sv[2], e) + truth_atol
        kappa = eps / W + gamma(n, dtype)
        centroid = gamma(n + 1, dtype) * float(max(np.abs(s).max(), np.abs(r).max())) + data_atol
        tb = 0.0 if t is None else float(np.abs(t[b]).max())
        trans_b = kappa * tb + 3.0 * centroid + rot_b * float(np.abs(sc).sum())
        trans_b += gamma(4, dtype) * float(np.abs(rc).max() + np.linalg.norm(sc))
        rot, trans = max(rot, rot_b), max(trans, trans_b)
    return rot, trans


def dual_softmax_rtol(dtype, logit_atol: float, terms: int) -> float:
    """Relative difference of two evaluations of a dual-softmax score (row softmax x column
    softmax of the same logits, or s_ij^2 / (sum_k s_ik sum_k s_kj)) whose logits differ by up to
    `logit_atol`: each softmax within softmax_rtol plus the other evaluation's own rounding
    (gamma(terms + 6)), and the product's rounding in each."""
    one = softmax_rtol(dtype, logit_atol, terms) + gamma(terms + 6, dtype)
    return (1.0 + one) ** 2 - 1.0 + 2.0 * unit_roundoff(dtype)


# How far a registered pose may move when only the arithmetic changes (another CPU kernel path,
# another thread count: other summation orders). Not a rounding bound: a last-bit difference can
# flip a discrete choice (a top-k tie, a hypothesis of equal inlier count, a point on an inlier
# threshold), which moves a pose by the weight of one correspondence. Measured on the real dev
# pairs and bag (test_kernel_paths.py, benchmarks/bench_kernel_paths.py): <= 4e-6 deg / 2e-7 m;
# the bound is the precision the README states, far below the accuracy against ground truth.
POSE_AGREEMENT = {"rotation_deg": 0.01, "translation_m": 0.001}


def pose_difference(a, b) -> dict:
    """Rotation (deg) and translation (m) between two 4x4 poses, as POSE_AGREEMENT's keys."""
    from dipr_ros.core.geometry import relative_rotation_error, relative_translation_error

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return {"rotation_deg": relative_rotation_error(a, b), "translation_m": relative_translation_error(a, b)}


def poses_agree(a, b) -> bool:
    d = pose_difference(a, b)
    return all(d[k] <= POSE_AGREEMENT[k] for k in POSE_AGREEMENT)
