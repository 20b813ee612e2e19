import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pliant.control.errors import InvalidInputError, OutOfRangeError
from pliant.control.params import default_params
from pliant.control.stiffness import StiffnessModel, fit_stiffness

M = default_params().stiffness


def test_stiffness_default_endpoints_match_paper():
    assert M.stiffness(0.080) == pytest.approx(80.0, abs=0.1)
    assert M.stiffness(0.195) == pytest.approx(290.0, abs=0.1)
    assert M.k_range == pytest.approx((80.0, 290.0), abs=0.1)
    assert M.increasing  # stiffer when extended


@given(st.floats(0.080, 0.195))
def test_stiffness_height_for_inverts_stiffness(z):
    assert M.height_for(M.stiffness(z)) == pytest.approx(z, abs=1e-9)


def test_stiffness_outside_range_is_a_clear_error():
    with pytest.raises(OutOfRangeError, match="outside the characterised range"):
        M.height_for(300.0)
    with pytest.raises(OutOfRangeError, match="mm"):
        M.stiffness(0.05)
    with pytest.raises(InvalidInputError):
        M.height_for(float("nan"))


def test_stiffness_model_must_be_invertible():
    with pytest.raises(InvalidInputError, match="monotonic"):
        StiffnessModel(100.0, -2000.0, 10000.0, 0.05, 0.15)  # minimum at 0.1 m inside the range


HEIGHTS = np.arange(0.080, 0.1951, 0.005)


def _synthetic(model, noise_N, rng, heights=HEIGHTS):
    H, D, F = [], [], []
    for z in heights:
        for d_mm in range(1, 16):  # 1 mm push increments, as in the paper
            d = d_mm * 1e-3
            H.append(z)
            D.append(d)
            F.append(model.stiffness(z) * d + rng.normal(0, noise_N))
    return np.array(H), np.array(D), np.array(F)


def test_stiffness_fit_recovers_known_coefficients_from_noisy_samples():
    rng = np.random.default_rng(42)
    true = StiffnessModel(40.0, -150.0, 8000.0, 0.08, 0.195)
    H, D, F = _synthetic(true, 0.05, rng)
    fit = fit_stiffness(H, D, F)
    assert fit.heights_m.size == 24
    z = np.linspace(0.08, 0.195, 50)
    k_true = true.c0 + true.c1 * z + true.c2 * z**2
    k_fit = fit.model.c0 + fit.model.c1 * z + fit.model.c2 * z**2
    assert np.max(np.abs(k_fit - k_true)) < 2.0  # N/m, over the whole range
    assert fit.fit_rmse_N == pytest.approx(0.05, rel=0.2)  # the residual is the noise
    assert fit.model.z_min == pytest.approx(0.08) and fit.model.z_max == pytest.approx(0.195)


def test_stiffness_fit_is_exact_without_noise():
    rng = np.random.default_rng(0)
    H, D, F = _synthetic(M, 0.0, rng)
    fit = fit_stiffness(H, D, F)
    assert fit.coefficients == pytest.approx((M.c0, M.c1, M.c2), rel=1e-8)


def test_stiffness_fit_rejects_bad_samples():
    with pytest.raises(InvalidInputError):
        fit_stiffness([0.1, 0.1], [0.001, 0.002], [0.1, 0.2])  # one height only
    with pytest.raises(InvalidInputError):
        fit_stiffness([0.1, 0.12, 0.14], [0.001, np.nan, 0.001], [0.1, 0.2, 0.3])
    with pytest.raises(InvalidInputError):
        fit_stiffness([0.1, 0.12], [0.001], [0.1])


def test_stiffness_accepts_the_papers_rounded_290():
    assert M.height_for(290.0) == pytest.approx(0.195)
    with pytest.raises(OutOfRangeError):
        M.height_for(291.0)
