"""The gain design: the ARE (30), its closed form for diagonal M, and the K <-> M map."""

import numpy as np
import pytest

from voltswarm.agents.riccati import DEFAULT_GAIN, A, B, M_from_gain, are_residual, gain_from_M, solve_are

_G = np.random.default_rng(7).normal(size=(2, 2))
M_CASES = {
    "identity": np.eye(2),
    "default design": np.diag([3600.0, 24.0]),
    "coupled": np.array([[2.0, 0.5], [0.5, 1.0]]),
    "random SPD": _G @ _G.T + 0.1 * np.eye(2),
    "small": 1e-3 * np.eye(2),
}


@pytest.mark.parametrize("M", M_CASES.values(), ids=M_CASES.keys())
def test_are_solution_satisfies_eq30(M):
    P = solve_are(M)
    residual = P @ A + A.T @ P - P @ B @ B.T @ P + M  # written out again, not are_residual
    assert np.max(np.abs(residual)) < 1e-9
    assert np.max(np.abs(are_residual(P, M))) < 1e-9
    assert np.allclose(P, P.T, atol=0.0)
    assert np.min(np.linalg.eigvalsh(P)) > 0.0
    assert np.max(np.linalg.eigvals(A - B @ B.T @ P).real) < 0.0  # the LQR loop is stable


@pytest.mark.parametrize("q1, q2", [(1.0, 1.0), (3600.0, 24.0), (0.01, 5.0), (100.0, 0.1)])
def test_gain_matches_closed_form_for_diagonal_M(q1, q2):
    # (1,1): p12² = q1; (2,2): p22² = q2 + 2·p12; K = [p12, p22]
    expected = np.array([np.sqrt(q1), np.sqrt(q2 + 2.0 * np.sqrt(q1))])
    np.testing.assert_allclose(gain_from_M(np.diag([q1, q2])), expected, rtol=1e-10)


def test_default_gain_is_the_documented_design():
    np.testing.assert_allclose(M_from_gain(*DEFAULT_GAIN), np.diag([3600.0, 24.0]), rtol=0, atol=0)
    np.testing.assert_allclose(gain_from_M(M_from_gain(*DEFAULT_GAIN)), DEFAULT_GAIN, rtol=1e-12)
    np.testing.assert_allclose(gain_from_M(np.eye(2)), [1.0, np.sqrt(3.0)], rtol=1e-12)


@pytest.mark.parametrize("k1, k2", [(60.0, 12.0), (1.0, 1.5), (5.0, 3.17)])
def test_any_gain_with_k2_squared_above_2k1_round_trips(k1, k2):
    np.testing.assert_allclose(gain_from_M(M_from_gain(k1, k2)), [k1, k2], rtol=1e-9)


@pytest.mark.parametrize("k1, k2", [(60.0, 10.0), (2.0, 2.0), (0.0, 1.0), (-1.0, 5.0), (1.0, -3.0)])
def test_gain_that_is_no_lqr_gain_is_rejected(k1, k2):
    with pytest.raises(ValueError, match=r"k1 > 0|k2² > 2·k1"):
        M_from_gain(k1, k2)


@pytest.mark.parametrize(
    "M", [np.diag([1.0, 0.0]), np.diag([1.0, -1.0]), np.array([[1.0, 2.0], [0.0, 1.0]]), np.eye(3)]
)
def test_solve_are_rejects_M_that_is_not_positive_definite(M):
    with pytest.raises(ValueError, match="M must"):
        solve_are(M)
