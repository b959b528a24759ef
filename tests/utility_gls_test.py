"""comparisons/utility_gls.py: it measures the sweep's own datasets, and its weightings do what they say."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))
import generators as gen  # noqa: E402
import utility_gls as ug  # noqa: E402

CASE = {"gen": "scipy-zoh", "plant": "random", "design": "three-short", "level": 0.01, "seed": 4}


def test_prais_winsten_turns_the_generators_ar1_noise_back_into_its_white_draws():
    phi = 0.9
    w = np.random.default_rng(3).standard_normal((500, 1))
    e = gen.ar1_noise(w.shape, phi, np.random.default_rng(3))  # the same draws, filtered
    Fw, yw = ug._prais_winsten(e, e[:, 0], phi)
    assert np.allclose(Fw, w, atol=1e-12) and np.allclose(yw, w[:, 0], atol=1e-12)


def test_the_first_draw_is_the_sweeps_dataset_and_the_levels_are_its_noise():
    case = dict(CASE, kind="per-channel")
    ds, _, p = gen.well_specified(case["gen"], case["plant"], case["design"], case["kind"], case["level"],
                                  case["seed"])
    clean, _ = gen.clean_data(case["gen"], p, case["design"], case["seed"])
    trajs, sigma = ug.noisy_draw(clean, case, 0)
    noise = []
    for tr, (_, X, U, _, xi), (_, Xc, Uc, _, xic), s in zip(ds, trajs, clean, sigma):
        assert np.array_equal(tr.X, X) and np.array_equal(tr.U, U) and np.array_equal(tr.xi, xi)
        noise.append(np.column_stack([X - Xc, U - Uc, xi - xic]) / s)
    rms = np.sqrt(np.mean(np.vstack(noise) ** 2, axis=0))  # unit-variance draws, thousands of samples each
    assert np.all(np.abs(rms - 1) < 0.15)


def test_weighting_the_rows_by_their_true_error_does_not_lose_to_plain_least_squares():
    # per-channel noise on the weakly excited plant: rows whose error is mostly a noisy channel count less
    rec = ug.run_case(dict(CASE, kind="per-channel"), draws=4)
    assert ug.rms(rec["errors"]["oracle"]) < ug.rms(rec["errors"]["ols"])
