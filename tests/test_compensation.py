"""Sensor-reduction compensation (eqs. 20-26) against an independent derivation
and the paper's published numbers."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import CONFIG
from exo_fusion.compensation import (
    baseline_noise,
    compensated_noise,
    contributions,
    dynamics_error,
    selection_matrix,
    uncompensated_noise,
)
from exo_fusion.kalman import FilterModel, KalmanFusion, steady_state
from exo_fusion.params import DEFAULT_NOISE, load_config, validate
from exo_fusion.sensors import (
    FULL_SET,
    FusionError,
    measurement_matrix,
    measurement_rows,
)

REDUCED = [("lower", "wrist"), ("upper", "wrist")]
Q = np.array([40.0, 40.0, 40.0, 15.0, 15.0, 1.6, 1.6])
DT = 1e-3


@pytest.fixture
def full_noise() -> np.ndarray:
    return baseline_noise(DEFAULT_NOISE)


def test_e_for_configuration_b_is_the_papers_eq_22():
    e = selection_matrix(("lower", "wrist"))
    expected = np.vstack([np.hstack([np.eye(3), np.zeros((3, 9))]), np.eye(12)])
    np.testing.assert_array_equal(e, expected)


@pytest.mark.parametrize("subset", REDUCED)
@pytest.mark.parametrize("takeover", ["proximal", "distal"])
def test_e_relates_the_measurement_matrices(subset, takeover):
    e = selection_matrix(subset, takeover)
    np.testing.assert_array_equal(measurement_matrix(FULL_SET), e @ measurement_matrix(subset))
    assert np.all(e.sum(axis=1) == 1)  # each full row is taken by exactly one row


def test_takeover_rule_decides_who_takes_the_lower_sensors_shoulder_rows():
    rows = measurement_rows(("upper", "wrist"))
    for rule, heir in (("proximal", "upper"), ("distal", "wrist")):
        e = selection_matrix(("upper", "wrist"), rule)
        lower_j1 = measurement_rows(FULL_SET).index(("lower", 1))
        assert rows[int(np.argmax(e[lower_j1]))] == (heir, 1)
    with pytest.raises(FusionError, match="takeover"):
        selection_matrix(("upper", "wrist"), "nearest")


@pytest.mark.parametrize("subset", REDUCED)
@pytest.mark.parametrize("takeover", ["proximal", "distal"])
def test_eq_21_holds(full_noise, subset, takeover):
    r_sub = compensated_noise(full_noise, Q, DT, subset, takeover)
    p = steady_state(FilterModel(FULL_SET, full_noise, Q, DT)).prior_covariance
    h, h_sub = measurement_matrix(FULL_SET), measurement_matrix(subset)
    left = h.T @ np.linalg.inv(h @ p @ h.T + full_noise) @ h
    right = h_sub.T @ np.linalg.inv(h_sub @ p @ h_sub.T + r_sub) @ h_sub
    np.testing.assert_allclose(left, right, rtol=1e-9, atol=1e-9 * np.max(np.abs(left)))


@pytest.mark.parametrize("subset", REDUCED)
@pytest.mark.parametrize("takeover", ["proximal", "distal"])
def test_compensated_noise_is_the_harmonic_sum_of_the_merged_rows(full_noise, subset, takeover):
    """Independent derivation (Sherman-Morrison per joint, diagonal R and Q): eq. 24
    gives a diagonal R̃ whose row (s', j) has 1/r̃ = Σ 1/r over the full rows E sends to it,
    whatever P∞ is."""
    r_sub = compensated_noise(full_noise, Q, DT, subset, takeover)
    e = selection_matrix(subset, takeover)
    expected = 1.0 / (e.T @ (1.0 / np.diag(full_noise)))
    np.testing.assert_allclose(np.diag(r_sub), expected, rtol=1e-9)
    off = r_sub - np.diag(np.diag(r_sub))
    assert np.max(np.abs(off)) < 1e-12 * np.max(np.diag(r_sub))
    np.linalg.cholesky(r_sub)  # symmetric positive definite


@pytest.mark.parametrize("subset", REDUCED)
def test_dynamics_error_is_round_off_when_compensated_and_not_otherwise(subset):
    for compensate, bound in ((True, 1e-12), (False, None)):
        model, full, base = validate({"sensors": list(subset), "compensate": compensate,
                                      "uncompensated": "rows_removed"}).build()
        error = dynamics_error(base, full, steady_state(model), model)
        if bound is not None:
            assert error < bound
        else:
            assert error > 1e-3


@pytest.mark.parametrize("subset", REDUCED)
def test_compensated_filter_answers_a_true_torque_like_the_full_set(subset, rng):
    """K∞H = K̃∞H_sub means the same Γ̂ for the same true torque Γ (the same 'feel')."""
    full_model, _, _ = validate({"sensors": list(FULL_SET)}).build()
    t = np.arange(2000) * DT
    gamma = np.stack([np.sin(2 * np.pi * (0.5 + 0.1 * j) * t) for j in range(7)], axis=1)
    outputs = {}
    for name, sensors, compensate in (("A", FULL_SET, True), ("cp", subset, True),
                                      ("uncp", subset, False)):
        model = validate({"sensors": list(sensors), "compensate": compensate,
                          "uncompensated": "rows_removed"}).build()[0]
        kf = KalmanFusion(model, "steady_state")
        h = model.measurement_matrix
        outputs[name] = np.array([kf.update(h @ g).copy() for g in gamma])
    np.testing.assert_allclose(outputs["cp"], outputs["A"], atol=1e-10)
    assert np.max(np.abs(outputs["uncp"] - outputs["A"])) > 1e-3


def test_paper_eqs_25_26_are_reproduced_by_the_shipped_files():
    """Lower sensor's share of joint 1: about 0.256 in A, about 0.767 in B (eqs. 25-26)."""
    a = load_config(CONFIG / "config_a.yaml").build()[0]
    b = load_config(CONFIG / "config_b.yaml").build()[0]
    share_a = contributions(a.measurement_noise, a.sensors)["lower"][0]
    share_b = contributions(b.measurement_noise, b.sensors)["lower"][0]
    assert share_a == pytest.approx(0.256, abs=0.0005)
    assert share_b == pytest.approx(0.767, abs=0.0005)


def test_contributions_are_the_steady_state_gain_shares():
    """The paper reads shares off R; in steady state they are the shares of K∞."""
    for sensors in (FULL_SET, *REDUCED):
        model = validate({"sensors": list(sensors)}).build()[0]
        gain = steady_state(model).gain
        shares = contributions(model.measurement_noise, model.sensors)
        for r, (s, j) in enumerate(model.rows):
            column = [i for i, (_, jj) in enumerate(model.rows) if jj == j]
            assert shares[s][j - 1] == pytest.approx(gain[j - 1, r] / gain[j - 1, column].sum())
        for s in FULL_SET:
            if s not in sensors:
                assert shares[s] == [None] * 7


def test_uncompensated_noise_drops_the_missing_rows(full_noise):
    r = uncompensated_noise(full_noise, ("upper", "wrist"))
    keep = [i for i, (s, _) in enumerate(measurement_rows(FULL_SET)) if s != "lower"]
    np.testing.assert_array_equal(r, full_noise[np.ix_(keep, keep)])


def test_closed_form_of_eq_24_holds_for_correlated_noise(rng):
    """Independent derivation (push-through identity, H = E H_sub): eq. 24 equals
    (Eᵀ R⁻¹ E)⁻¹ for any SPD R, whatever P∞; checked with a random correlated R."""
    a = rng.normal(size=(15, 15))
    r = 1e-3 * (a @ a.T / 15 + np.eye(15))
    for subset in REDUCED:
        e = selection_matrix(subset)
        expected = np.linalg.inv(e.T @ np.linalg.inv(r) @ e)
        np.testing.assert_allclose(compensated_noise(r, Q, DT, subset), expected, rtol=1e-6)


@pytest.mark.parametrize("scale, q", [(1e-10, None), (1e-12, 1e9)])
def test_a_covariance_that_eq_24_cannot_resolve_is_refused(scale, q):
    """Variances far below P∞: the subtraction in eq. 24 loses the answer; it is
    refused rather than returned wrong (found in review: 73 % off at 1e-10)."""
    values = {f"noise.{s}": [v * scale for v in vs] for s, vs in DEFAULT_NOISE.items()}
    if q is not None:
        values["process_noise"] = [q] * 7
    config = validate({"sensors": ["lower", "wrist"], **values})
    with pytest.raises(FusionError,
                       match="lost precision|not positive definite|singular|no steady-state"):
        config.build()


@pytest.mark.parametrize("noise, message", [
    ({"upper": [1e-3] * 3, "lower": [1e-3] * 5}, "noise.wrist is missing"),
    ({**DEFAULT_NOISE, "upper": [1e-3] * 2}, "noise.upper has 2 values"),
    ({**DEFAULT_NOISE, "lower": [1e-3, 1e-3, 0.0, 1e-3, 1e-3]}, "finite and positive"),
    ({**DEFAULT_NOISE, "wrist": [np.nan] * 7}, "finite and positive"),
])
def test_bad_baseline_noise_is_refused(noise, message):
    with pytest.raises(FusionError, match=message):
        baseline_noise(noise)
