import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

import ioc
from ioc.data.simulate import SinusoidProbe, add_noise, simulate_trajectory


@pytest.mark.parametrize("name", ioc.scenario_names())
def test_pure_expert_matches_matrix_exponential_or_powers(name):
    sc = ioc.get_scenario(name)
    K = sc.truth()["K"]
    tr = sc.dataset()[0]
    assert not tr.is_exploratory
    Acl = sc.system.A - sc.system.B @ K
    if sc.system.is_discrete:  # x[k] = (A - BK)^k x[0], one matrix power at a time
        exact = np.stack([np.linalg.matrix_power(Acl, k) @ tr.X[0] for k in range(tr.k)])
        at = np.arange(tr.k)
    else:  # the exponential at every 25th sample and the last: SciPy's batched expm is slow
        at = np.r_[0:tr.k:25, tr.k - 1]
        exact = np.einsum("kab,b->ka", expm(Acl[None] * tr.t[at, None, None]), tr.X[0])
    rel = np.abs(tr.X[at] - exact).max() / np.abs(exact).max()
    assert rel <= 1e-9
    np.testing.assert_allclose(tr.U, -tr.X @ K.T, rtol=0, atol=1e-12 * np.abs(tr.U).max())


def test_long_uniform_trajectory_stays_exact():
    sc = ioc.get_scenario("f16-nondiagonal")
    K = sc.truth()["K"]
    t = np.linspace(0, 30, 30001)
    tr = simulate_trajectory(sc.system, sc.cost, [1, 2, -1], t, utility=False)
    # The oracle at every 250th sample, the end included: a drift of the stepping grows along the record.
    at = np.r_[0:t.size:250, t.size - 1]
    exact = np.einsum("kab,b->ka", expm((sc.system.A - sc.system.B @ K)[None] * t[at, None, None]), tr.X[0])
    assert np.abs(tr.X[at] - exact).max() / np.abs(exact).max() <= 1e-9


def test_probed_trajectory_matches_high_accuracy_ode_solution():
    sc = ioc.get_scenario("f16-diagonal")
    K = sc.truth()["K"]
    probe = SinusoidProbe((1.0, 3.0), (0.5, 0.2), seed=4)
    t = np.linspace(0, 5, 501)
    tr = simulate_trajectory(sc.system, sc.cost, [0.3, -0.2, 0.1], t, probe)
    Acl = sc.system.A - sc.system.B @ K
    sol = solve_ivp(lambda s, x: Acl @ x + sc.system.B @ probe(np.array([s]), 1)[0], (0, 5), tr.X[0],
                    t_eval=t, rtol=1e-12, atol=1e-14, method="DOP853")
    assert np.abs(sol.y.T - tr.X).max() / np.abs(tr.X).max() < 1e-9
    np.testing.assert_allclose(tr.V, probe(t, 1), atol=1e-12)
    np.testing.assert_allclose(tr.U, -tr.X @ K.T + tr.V, atol=1e-12)
    np.testing.assert_allclose(tr.xi, sc.cost.stage_cost(tr.X, tr.U), rtol=1e-12)


def test_nonuniform_sampling_is_exact_too():
    sc = ioc.get_scenario("f16-diagonal")
    t = np.cumsum(np.r_[0, np.random.default_rng(0).uniform(0.005, 0.02, 300)])
    tr = simulate_trajectory(sc.system, sc.cost, [1, 0, 0], t)
    K = sc.truth()["K"]
    at = np.r_[0:t.size:10, t.size - 1]  # every 10th sample: the irregular steps lie between them
    exact = np.einsum("kab,b->ka", expm((sc.system.A - sc.system.B @ K)[None] * t[at, None, None]), tr.X[0])
    assert np.abs(tr.X[at] - exact).max() <= 1e-9 * np.abs(exact).max()


def test_utility_availability_masks():
    sc = ioc.get_scenario("f16-diagonal")
    specs = sc.specs
    full = ioc.simulate_dataset(sc.system, sc.cost, specs, utility="all")
    expert = ioc.simulate_dataset(sc.system, sc.cost, specs, utility="expert")
    none = ioc.simulate_dataset(sc.system, sc.cost, specs, utility="none")
    assert all(tr.xi is not None for tr in full)
    assert [tr.xi is not None for tr in expert] == [not tr.is_exploratory for tr in expert]
    assert not none.has_utility
    assert ioc.get_scenario("f16-diagonal-expert-utility").dataset()[1].xi is None


def test_probe_seed_changes_phases_and_is_reproducible():
    sc = ioc.get_scenario("f16-diagonal")
    a, b, c = sc.dataset(seed=0), sc.dataset(seed=0), sc.dataset(seed=1)
    np.testing.assert_array_equal(a[1].X, b[1].X)
    assert not np.allclose(a[1].V, c[1].V)


def test_noise_is_relative_seeded_and_spares_the_probe(rng):
    sc = ioc.get_scenario("f16-nondiagonal")
    clean = sc.dataset()[1]
    noisy = add_noise(clean, 0.01, np.random.default_rng(1))
    again = add_noise(clean, 0.01, np.random.default_rng(1))
    np.testing.assert_array_equal(noisy.X, again.X)
    np.testing.assert_array_equal(noisy.V, clean.V)
    rel = np.std(noisy.X - clean.X, axis=0) / np.sqrt(np.mean(clean.X ** 2, axis=0))
    np.testing.assert_allclose(rel, 0.01, rtol=0.1)
    with pytest.raises(ioc.InputError, match="noise"):
        add_noise(clean, -1.0, rng)


def test_probe_rejects_bad_frequencies():
    with pytest.raises(ioc.InputError, match="frequencies"):
        SinusoidProbe((0.0, 1.0)).matrices(1)
    with pytest.raises(ioc.InputError, match="amplitudes"):
        SinusoidProbe((1.0, 2.0), amplitudes=(1.0, 2.0, 3.0)).matrices(1)
