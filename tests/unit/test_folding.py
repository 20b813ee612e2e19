import numpy as np
import pytest

from pliant.control.folding import CAUTION, CRITICAL, OK, assess, force_to_fold_N, level_rank
from pliant.control.params import default_params

P = default_params()
G, M, F = P.delta, P.stiffness, P.folding


def push(z, force_N):
    return assess([0, 0, z], [0, 0, -force_N], G, M, F)


def test_folding_extended_arm_folds_at_the_knee_near_4N():
    assert force_to_fold_N([0, 0, 0.195], M, F) == pytest.approx(4.0)
    assert push(0.195, 3.9).mode == "knee"
    assert not push(0.195, 3.9).folded
    assert push(0.195, 4.01).folded


def test_folding_retracted_arm_folds_at_the_ankle_near_2N():
    assert force_to_fold_N([0, 0, 0.080], M, F) == pytest.approx(2.0)
    s = push(0.080, 2.01)
    assert s.folded and s.mode == "ankle"


def test_folding_mid_range_folds_later():
    assert force_to_fold_N([0, 0, 0.1375], M, F) > 2 * force_to_fold_N([0, 0, 0.195], M, F)


def test_folding_levels_rise_with_load():
    levels = [push(0.195, f).level for f in (0.0, 1.0, 2.0, 2.5, 3.3, 3.9)]
    ranks = [level_rank(x) for x in levels]
    assert ranks == sorted(ranks)
    assert levels[0] == OK and levels[-1] == CRITICAL and CAUTION in levels


def test_folding_reason_is_readable_and_uses_stiffness():
    s = push(0.195, 3.0)
    assert "knee" in s.reason and "N" in s.reason and "mm" in s.reason
    assert s.compression_to_fold_m == pytest.approx((4.0 - 3.0) / M.stiffness(0.195), rel=1e-6)
    assert s.stiffness_N_per_m == pytest.approx(290.0, abs=0.1)


def test_folding_pulling_does_not_load_the_folds():
    s = assess([0, 0, 0.15], [0, 0, 3.0], G, M, F)  # force away from the base
    assert s.load_N == 0.0 and s.level == OK


def test_folding_warns_near_joint_limits_without_load():
    s = push(0.1978, 0.0)
    assert s.level == CAUTION and "limit" in s.reason


def test_folding_margins_are_finite_for_any_finite_input():
    rng = np.random.default_rng(1)
    for _ in range(300):
        s = assess(rng.normal(0, 0.1, 3), rng.normal(0, 20, 3), G, M, F)
        assert np.isfinite([s.knee_margin, s.ankle_margin, s.load_N]).all()
        assert s.level in (OK, CAUTION, CRITICAL)


def test_folding_levels_switch_exactly_at_the_parameter_files_margins():
    """The default file's thresholds (critical below a 30 % margin, caution below 45 %), pinned at
    both sides of each, on the monitor's level and on the one level function every screen shows."""
    from pliant.control.folding import margin_level

    assert (F.critical_margin, F.caution_margin) == (0.3, 0.45)
    fk = force_to_fold_N([0, 0, 0.195], M, F)  # knee, 4 N
    for margin, level in ((0.28, CRITICAL), (0.32, CAUTION), (0.43, CAUTION), (0.47, OK)):
        s = push(0.195, (1.0 - margin) * fk)
        assert s.knee_margin == pytest.approx(margin)
        assert s.level == level, (margin, s.level)
        assert margin_level(margin, F) == level
    assert margin_level(F.critical_margin, F) == CAUTION  # at the threshold: the lower level
    assert margin_level(F.caution_margin, F) == OK
    assert [level_rank(x) for x in (OK, CAUTION, CRITICAL)] == [0, 1, 2]
