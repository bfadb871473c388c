"""Issue #18: results unchanged. The closed-loop metrics of the 15 Table 3 setups on T1-T6 and a
50-variant Monte Carlo batch, in the ideal and in the realistic plant, equal the stored ones
(tests/data/reference_results.json, written by the code of the commit that stored it:
tests/support/reference_results.py) to 1e-9 relative. A speed-up that changes a figure fails here;
a change of results that is intended regenerates the file in its own commit and says why."""

from __future__ import annotations

import json

import pytest

from tests.support import reference_results as ref

RTOL = 1e-9


def test_the_comparison_sees_a_change_of_one_figure():
    stored = {"table3": {"T1/pid-1": {"iae_m": 0.03, "mle_m": float("nan"), "success": True}}}
    same = {"table3": {"T1/pid-1": {"iae_m": 0.03 * (1 + 1e-12), "mle_m": float("nan"), "success": True}}}
    assert ref.differences(stored, same, RTOL) == []
    moved = {"table3": {"T1/pid-1": {"iae_m": 0.03 * (1 + 1e-8), "mle_m": 0.1, "success": False}}}
    assert len(ref.differences(stored, moved, RTOL)) == 3
    assert ref.differences(stored, {"table3": {}}, RTOL) == ["table3 T1/pid-1: missing"]


@pytest.mark.slow  # twice (ideal and realistic plant) 90 runs of T1-T6 and 250 of T5 in seven batches: ~80 s
def test_the_closed_loop_results_equal_the_stored_reference():
    stored = json.loads(ref.STORED.read_text())
    for plant in ("ideal", "realistic"):
        assert len(stored[f"{plant}/table3"]) == 15 * 6
        assert len(stored[f"{plant}/monte_carlo"]) == 5 * ref.MC_VARIANTS
    bad = ref.differences(stored, ref.compute(), RTOL)
    assert not bad, f"{len(bad)} figures moved, e.g. " + "; ".join(bad[:5])
