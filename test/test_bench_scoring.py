"""benchmarks/scoring.py: the summary of scored pairs."""

from __future__ import annotations

import numpy as np
import pytest

from numerics import elementwise_rtol
from scoring import summarize


def test_summarize_and_overlap_split():
    rows = [
        {
            "success": True,
            "rre_deg": 1.0,
            "rte_m": 0.1,
            "rmse_m": None,
            "time_s": 0.2,
            "overlap": 0.2,
            "info": {},
        },
        {
            "success": False,
            "rre_deg": 30.0,
            "rte_m": 5.0,
            "rmse_m": None,
            "time_s": 0.4,
            "overlap": 0.5,
            "info": {},
            "error": "x",
        },
    ]
    s = summarize(rows)
    assert s["n"] == 2 and s["rr"] == 0.5 and s["errors"] == 1
    # the median of 1 and 30 is exact; the p90 interpolates 0.2 and 0.4 (decimals within u, and
    # numpy's lerp rounds 3 times on terms <= 0.4)
    p90_atol = elementwise_rtol(np.float64, 6) * 0.4
    assert s["rre_median_deg"] == 15.5 and s["time_p90_s"] == pytest.approx(0.38, rel=0, abs=p90_atol)
    assert s["rr_overlap_below_30"] == 1.0 and s["rr_overlap_30_up"] == 0.0
