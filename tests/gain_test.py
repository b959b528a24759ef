import numpy as np
import pytest

import ioc
from ioc.data.simulate import add_noise


@pytest.mark.parametrize("name", ["f16-diagonal", "cartpole-unstable", "two-mass-mimo"])
@pytest.mark.parametrize("method", ["ls", "tls"])
def test_gain_is_exact_on_noise_free_data(name, method):
    sc = ioc.get_scenario(name)
    K = ioc.estimate_gain(sc.dataset(), method)
    np.testing.assert_allclose(K, sc.truth()["K"], rtol=1e-9, atol=1e-10 * np.abs(sc.truth()["K"]).max())


def test_tls_beats_least_squares_on_noisy_states_and_inputs():
    sc = ioc.get_scenario("f16-nondiagonal")
    K = sc.truth()["K"]
    wins, errs = 0, []
    for seed in range(6):
        ds = sc.dataset(seed=seed, noise=0.1)
        e_ls = ioc.gain_error(ioc.estimate_gain(ds, "ls"), K)
        e_tls = ioc.gain_error(ioc.estimate_gain(ds, "tls"), K)
        errs.append((e_ls, e_tls))
        wins += e_tls < e_ls
    assert wins >= 5, errs
    assert np.median([e[1] for e in errs]) < np.median([e[0] for e in errs])


def test_gain_estimator_checks():
    ds = ioc.get_scenario("f16-diagonal").dataset()
    with pytest.raises(ioc.InputError, match="estimator"):
        ioc.estimate_gain(ds, "pca")
    t = np.linspace(0, 1, 11)
    flat = ioc.Dataset.of(ioc.Trajectory(t, np.outer(np.exp(-t), [1.0, 1.0]), -np.exp(-t)))
    with pytest.raises(ioc.NotIdentifiableError, match="span only 1 of 2"):
        ioc.estimate_gain(flat)


def test_noisy_dataset_differs_from_clean():
    sc = ioc.get_scenario("f16-diagonal")
    clean, noisy = sc.dataset()[0], add_noise(sc.dataset()[0], 0.01, np.random.default_rng(0))
    assert not np.allclose(clean.X, noisy.X)
