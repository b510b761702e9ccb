"""The rank guard refuses a rank-deficient library unless told to fit it knowingly (issue 23, item 5)."""

import numpy as np
import pytest

from sindyc_ev.ev.models import make_model
from sindyc_ev.identification import IdentificationError, SINDyCEstimator
from sindyc_ev.signals import excite


@pytest.fixture(scope="module")
def two_level():
    # a two-level PRBS force: F_acc takes values {0, a} only, so F_acc² = a·F_acc
    return excite(make_model("general"), "prbs", duration_s=400, seed=2, amplitude=0.4)


def test_refused_by_default_and_the_message_names_the_override(two_level):
    with pytest.raises(IdentificationError, match=r"rank-deficient.*allow_ill_conditioned=True"):
        SINDyCEstimator(library="poly2", thresholds=(1e-3,)).fit([two_level])


def test_allow_ill_conditioned_fits_and_keeps_the_condition_number(two_level):
    est = SINDyCEstimator(library="poly2", thresholds=(1e-3,), allow_ill_conditioned=True).fit([two_level])
    assert np.isfinite(est.coef_).all()
    (w,) = est.warnings_
    assert w["what"] == "ill-conditioned library" and w["condition_number"] > 1e9
    assert "f_acc_n" in w["message"] and "not identifiable" in w["message"]
    multi = excite(make_model("general"), "am-prbs", duration_s=400, seed=2, amplitude=0.4)
    clean = SINDyCEstimator(library="poly2", thresholds=(1e-3,), allow_ill_conditioned=True).fit([multi])
    assert clean.warnings_ == []  # a multi-level input: the library is of full rank, nothing to warn about
