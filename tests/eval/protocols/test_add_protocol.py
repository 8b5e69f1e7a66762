"""ADD(-S) accuracy by visibility band (:func:`eval.protocols.add.accuracy_by_visibility`)."""

from __future__ import annotations

import numpy as np
import pytest

from eval.protocols.add import VISIBILITY_BANDS, accuracy_by_visibility


def test_accuracy_by_visibility_bins_half_open_and_keeps_visib_one():
    err = np.array([0.05, 0.2, 0.05, 0.05, 0.3])  # diameters: correct, wrong, correct, correct, wrong
    visib = np.array([0.05, 0.05, 0.5, 1.0, 0.95])
    rows = {r["band"]: r for r in accuracy_by_visibility(err, visib)}
    assert len(rows) == len(VISIBILITY_BANDS)
    assert rows["0.0-0.1"] == {"band": "0.0-0.1", "n": 2, "add_s": 0.5}
    assert rows["0.5-0.7"]["n"] == 1 and rows["0.4-0.5"]["n"] == 0  # 0.5 opens the next band
    assert rows["0.9-1.0"] == {"band": "0.9-1.0", "n": 2, "add_s": 0.5}  # visib 1.0 is counted
    assert np.isnan(rows["0.1-0.2"]["add_s"])


def test_accuracy_by_visibility_checks_shapes():
    with pytest.raises(ValueError, match=r"err_d and visib must both have shape \(N,\)"):
        accuracy_by_visibility(np.zeros(3), np.zeros(2))


@pytest.mark.parametrize(("kw", "match"), [({"fraction": float("nan")}, r"fraction=nan: need a fraction"),
                                           ({"fraction": 0.0}, r"fraction=0.0"),
                                           ({"auc_max_m": float("inf")}, r"auc_max_m=inf: need a finite")])
def test_evaluate_add_refuses_thresholds_that_score_everything_0(kw, match):
    # fraction=nan made every 'error < nan * diameter' false: perfect estimates scored 0 (issue 27)
    from eval.protocols.add import evaluate_add
    from synth.errors import UserError

    with pytest.raises(UserError, match=match):
        evaluate_add({}, [], {}, [], **kw)


@pytest.mark.parametrize("delta", [float("nan"), 0.0, float("inf")])
def test_evaluate_bop19_refuses_a_vsd_delta_that_is_not_a_tolerance(delta):
    from eval.protocols.bop import evaluate_bop19
    from synth.errors import UserError

    with pytest.raises(UserError, match=rf"vsd_delta={delta!r}: need a finite visibility tolerance"):
        evaluate_bop19({}, [], {}, [], vsd_delta=delta)
