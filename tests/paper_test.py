"""The paper's published matrices (Perrusquía & Guo 2022, Sec. IV) from the forward oracle."""

import numpy as np

import ioc
from ioc.data.scenarios import F16_A, F16_B, PAPER_F16_DIAGONAL, PAPER_F16_NONDIAGONAL


def test_diagonal_case_P_and_K_to_four_decimals(f16_truths):
    truth = f16_truths["f16-diagonal"]
    np.testing.assert_allclose(np.round(truth["P"], 4), PAPER_F16_DIAGONAL["P"], atol=1e-12)
    np.testing.assert_allclose(np.round(truth["K"], 4), PAPER_F16_DIAGONAL["K"], atol=1e-12)


def test_diagonal_case_printed_gain_has_a_typo(f16_truths):
    """The paper prints K_e[0] = -0.5919, but K_e = B'P_e / R is the last row of P_e: -0.5819."""
    K = f16_truths["f16-diagonal"]["K"]
    assert abs(K[0, 0] - PAPER_F16_DIAGONAL["K_printed"][0, 0]) > 5e-3
    np.testing.assert_allclose(K, (F16_B.T @ PAPER_F16_DIAGONAL["P"]) / 1.0, atol=1e-4)


def test_nondiagonal_case_P_and_K_to_four_decimals(f16_truths):
    truth = f16_truths["f16-nondiagonal"]
    np.testing.assert_allclose(np.round(truth["P"], 4), PAPER_F16_NONDIAGONAL["P"], atol=1e-12)
    np.testing.assert_allclose(np.round(truth["K"], 4), PAPER_F16_NONDIAGONAL["K"], atol=1e-12)


def test_riccati_residual_of_the_oracle(f16_truths):
    for name, truth in f16_truths.items():
        sc = ioc.get_scenario(name)
        P, S, R = truth["P"], sc.cost.S, sc.cost.R
        res = F16_A.T @ P + P @ F16_A - P @ F16_B @ np.linalg.solve(R, F16_B.T @ P) + S
        assert np.abs(res).max() < 1e-10 * np.abs(P).max()
