"""test/numerics.py: the rounding bounds hold (sums in many orders, float32 and float64), and no
test compares floating-point results with a literal tolerance that one CPU happened to satisfy."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import torch

from numerics import PHYSICAL_TOLERANCE, gamma, reduction_atol, softmax_rtol, unit_roundoff

TEST_DIR = Path(__file__).parent

# assert_allclose / allclose / isclose / approx / assert_close, by the name they are called with
CLOSE_CALLS = {"assert_allclose", "allclose", "isclose", "approx", "assert_close"}
TOLERANCE_KEYWORDS = {"rtol", "atol", "rel", "abs"}


@pytest.mark.parametrize("dtype", [np.float32, np.float64, torch.float32, torch.float64])
def test_unit_roundoff_and_gamma(dtype):
    u = {np.float32: 2.0**-24, torch.float32: 2.0**-24}.get(dtype, 2.0**-53)
    assert unit_roundoff(dtype) == u
    assert gamma(10, dtype) == 10 * u / (1 - 10 * u)
    with pytest.raises(ValueError, match="unbounded"):
        gamma(int(2 / u), dtype)


@pytest.mark.numerics
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_reduction_bound_holds_for_any_summation_order(dtype):
    rng = np.random.default_rng(0)
    for n in (3, 33, 1000):
        x = (rng.standard_normal(n) * 10.0 ** rng.uniform(-3, 3, n)).astype(dtype)
        exact = float(np.sum(x.astype(np.float128 if hasattr(np, "float128") else np.float64)))
        bound = reduction_atol(dtype, n, float(np.abs(x).astype(np.float64).sum())) / 2  # one evaluation
        for _ in range(20):
            perm = rng.permutation(n)
            seq = dtype(0)
            for v in x[perm]:  # strictly sequential, the worst order for the bound
                seq = dtype(seq + v)
            assert abs(float(seq) - exact) <= bound
            assert abs(float(np.sum(x[perm])) - exact) <= bound  # numpy's pairwise sum
            assert abs(float(torch.from_numpy(x[perm]).sum()) - exact) <= bound  # ATen's vectorised sum


@pytest.mark.numerics
def test_softmax_bound_holds_for_perturbed_logits():
    rng = np.random.default_rng(1)
    z = rng.uniform(-100, 100, (200, 33)).astype(np.float32)
    delta = 1e-3
    p = torch.softmax(torch.from_numpy(z).double(), 1).numpy()
    q = torch.softmax(torch.from_numpy(z + rng.uniform(-delta, delta, z.shape).astype(np.float32)), 1).numpy()
    keep = p > 1e-30  # below that float32 underflows to 0 or subnormals
    rel = np.abs(q[keep] - p[keep]) / p[keep]
    assert rel.max() <= softmax_rtol(np.float32, delta + 200 * unit_roundoff(np.float32), 33)


def _literal(node: ast.AST) -> float | None:
    """The value of a numeric literal such as 1e-9, -1e-9 or 2 * 1e-6; None for anything else."""
    try:
        value = ast.literal_eval(node)
    except ValueError:
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Mult):
            a, b = _literal(node.left), _literal(node.right)
            return None if a is None or b is None else a * b
        return None
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _call_name(node: ast.Call) -> str:
    f = node.func
    return f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""


def rounding_level_tolerances(source: str) -> list[tuple[int, str]]:
    """(line, what) of every closeness check in `source` whose tolerance is a literal below
    PHYSICAL_TOLERANCE (a number about rounding, not derived from test/numerics.py), or that has
    no tolerance at all (the library's default rtol is such a number too). A zero tolerance is an
    exact comparison and is allowed (as is assert_array_equal): it is a statement of identity."""
    tree = ast.parse(source)
    constants = {  # module-level NAME = literal: a tolerance given by name is still a literal
        t.id: node.value
        for node in tree.body
        if isinstance(node, ast.Assign)
        for t in node.targets
        if isinstance(t, ast.Name) and _literal(node.value) is not None
    }
    found = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Call) and _call_name(node) in CLOSE_CALLS):
            continue
        given = {k.arg: k.value for k in node.keywords if k.arg in TOLERANCE_KEYWORDS}
        if not given and len(node.args) <= 2:
            found.append((node.lineno, f"{_call_name(node)} with the default tolerance"))
        for key, value in given.items():
            v = _literal(constants.get(value.id, value) if isinstance(value, ast.Name) else value)
            if v is not None and 0.0 < abs(v) < PHYSICAL_TOLERANCE:
                found.append((node.lineno, f"{_call_name(node)} {key}={v:g}"))
    return found


def test_the_checker_finds_literal_rounding_tolerances():
    src = (
        "np.testing.assert_allclose(a, b, atol=1e-12)\n"
        "torch.allclose(a, b)\n"
        "x == pytest.approx(y, rel=2 * 1e-6)\n"
        "np.testing.assert_allclose(a, b, atol=reduction_atol(f64, 3, 10.0))\n"
        "np.testing.assert_allclose(a, b, atol=0.05)\n"
        "np.testing.assert_allclose(a, b, rtol=0, atol=0)\n"
        "TOL = 1e-9\n"
        "np.testing.assert_allclose(a, b, atol=TOL)\n"
    )
    assert sorted(line for line, _ in rounding_level_tolerances(src)) == [1, 2, 3, 8]


def test_no_test_uses_a_literal_rounding_tolerance():
    found = [
        f"{path.name}:{line}: {what}"
        for path in sorted(TEST_DIR.glob("*.py"))
        for line, what in rounding_level_tolerances(path.read_text())
    ]
    assert not found, (
        "tolerances about rounding must come from test/numerics.py (derived from the dtype and the "
        "size of the reduction), not from what one CPU produced:\n" + "\n".join(found)
    )
