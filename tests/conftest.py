import os

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(scope="session")
def f16_truths():
    import ioc

    return {name: ioc.get_scenario(name).truth() for name in ("f16-diagonal", "f16-nondiagonal")}


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def run_cli(capsys, *argv):
    """Run the CLI in-process; return (exit code, stdout, stderr)."""
    from ioc.apps.cli import main

    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_error_line(err):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    assert "Traceback" not in err


def delayed_digital_expert(delay):
    """dc-servo-200hz with the expert acting on the state ``delay`` samples old: optimal for no cost."""
    import ioc

    sc = ioc.get_scenario("dc-servo-200hz")
    K, A, B = sc.truth()["K"], sc.system.A, sc.system.B
    trajs = []
    for spec in sc.specs:
        t = np.arange(0, spec.duration + spec.dt / 2, spec.dt)
        V = spec.probe(t, 1) if spec.probe is not None else np.zeros((t.size, 1))
        X, U = np.zeros((t.size, 3)), np.zeros((t.size, 1))
        X[0] = spec.x0
        for k in range(t.size):
            U[k] = -K @ X[max(k - delay, 0)] + V[k]
            if k + 1 < t.size:
                X[k + 1] = A @ X[k] + B @ U[k]
        trajs.append(ioc.Trajectory(t, X, U, V if spec.probe is not None else None, sc.cost.stage_cost(X, U),
                                    spec.name))
    return ioc.Dataset(trajs, sc.system)


def assert_same_samples(a, b, names: bool = False):
    """Two datasets hold the same trajectories, sample for sample (and, with ``names``, the same names)."""
    assert len(a) == len(b)
    if names:
        assert [tr.name for tr in a] == [tr.name for tr in b]
    for x, y in zip(a, b):
        for field in ("t", "X", "U", "V", "xi"):
            u, v = getattr(x, field), getattr(y, field)
            assert (u is None) == (v is None), field
            if u is not None:
                np.testing.assert_array_equal(u, v)


def quiet_fit(*args, **kwargs):
    """``ioc.fit`` with its warnings silenced (tests that read the result's own warnings and flags)."""
    import warnings

    import ioc

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ioc.fit(*args, **kwargs)


def cross_oracle(system, S, R, N):
    """python-control's gain of the cost with the cross term ``2 x'Nu``."""
    import control

    if system.dt is None:
        return control.lqr(system.A, system.B, S, R, N)[0]
    return control.dlqr(system.A, system.B, S, R, N)[0]


def assert_cross_recovered(r, system, cost, N, tol=1e-8):
    """A certified fit with a cross term: ``S``, ``R``, ``N`` and python-control's gain to ``tol``, and
    ``[[S, N], [N', R]] ⪰ 0``."""
    import ioc

    assert r.status == "certified"
    scale = np.linalg.norm(np.block([[cost.S, N], [N.T, cost.R]]))
    for got, want in ((r.S, cost.S), (r.R, cost.R), (r.N, N)):
        assert np.linalg.norm(got - want) <= tol * scale
    assert ioc.gain_error(r.K, cross_oracle(system, cost.S, cost.R, N)) <= tol
    W = np.block([[r.S, r.N], [r.N.T, r.R]])
    assert np.linalg.eigvalsh(W).min() >= -1e-10 * np.linalg.norm(W)


def noisy_trajectory(t, X, U, V, xi, level, rng):
    """A trajectory with white noise at ``level`` × each channel's RMS on ``X``, ``U`` and ``xi`` (drawn in that
    order), and those noise levels ``(sx, su, sxi)``."""
    import ioc

    sx, su = level * np.sqrt(np.mean(X ** 2, axis=0)), level * np.sqrt(np.mean(U ** 2, axis=0))
    sxi = level * np.sqrt(np.mean(xi ** 2))
    noisy = ioc.Trajectory(t, X + sx * rng.standard_normal(X.shape), U + su * rng.standard_normal(U.shape), V=V,
                           xi=xi + sxi * rng.standard_normal(len(xi)))
    return noisy, (sx, su, sxi)
