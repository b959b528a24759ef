"""Weak directions: answered with an honest precision, or refused naming them (issue 28, items 1 and 5).

A direction of a model-free method's equations whose singular value is below what the data's noise puts
along it used to count as open, and the fit refused. On the weakly excited random plant of data seed 2
(``random-n5-m1-s2``) that was most of the false alarms: the utility rows alone determine S and R there
(utility-ls answers), the weak directions are the window equations' (P's), and with them kept the answer's
error is what its stated precision says (``comparisons/weak_excitation.py``). Where a direction of (S, R)
itself is below the noise — a state that records sensor noise alone — it may carry no information at all, and
the fit must still refuse.
"""

import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import ioc

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "comparisons"))
import weak_excitation as wx  # noqa: E402

#: An answer's S error may exceed its stated precision (one standard error), but not by more than this.
WITHIN = 3.0


def _fit(ds, method, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ioc.fit(ds, method, **kw)


def _weak_plant_data(generator, design, draw):
    case = {"plant": "random", "pseed": 2, "gen": generator, "design": design, "kind": "white", "level": 0.01,
            "draw": draw}
    return wx.dataset(case)


#: Draws (of comparisons/weak_excitation.py's white-noise datasets at 1 %) with directions below their noise.
WEAK_DRAWS = [("ioc-sim", "own", 0), ("pc-foh-sample", "own", 2), ("pc-foh-sample", "long", 2),
              ("scipy-ivp", "long", 3), ("ioc-sim", "three-short", 0), ("scipy-ivp", "three-short", 3)]


@pytest.mark.parametrize("generator,design,draw", WEAK_DRAWS)
@pytest.mark.parametrize("method", ["oneshot", "hippocampal"])
def test_where_the_utility_rows_determine_the_cost_the_model_free_methods_answer_within_their_precision(
        generator, design, draw, method):
    ds, _, p = _weak_plant_data(generator, design, draw)
    assert _fit(ds, "utility-ls", seed=draw).certificate.passed  # the utility rows alone determine (S, R)
    r = _fit(ds, method, seed=draw)
    error = np.linalg.norm(r.S - p.S) / np.linalg.norm(p.S)
    stated = r.certificate.precision["S"]
    assert error <= WITHIN * stated, (error, stated)
    assert r.converged  # a precision statement leaves converged alone (DESIGN §8)


def test_an_answer_that_kept_weak_directions_says_so_in_a_precision_warning():
    ds, _, _ = _weak_plant_data(*WEAK_DRAWS[0])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = ioc.fit(ds, "oneshot", seed=0)
    kept = r.diagnostics.get("weak_directions")
    assert kept is not None and kept > 0
    notes = [w for w in caught if issubclass(w.category, ioc.PrecisionWarning) and "weakly" in str(w.message)]
    assert notes and f"{kept} direction" in str(notes[0].message)
    assert r.status in ("certified", "not-certified")


def test_without_a_certificate_a_weak_direction_is_still_refused():
    # no certificate, no precision to state: the direction below the noise counts as open
    ds, _, _ = _weak_plant_data(*WEAK_DRAWS[0])
    assert _fit(ds, "oneshot", seed=0).diagnostics.get("weak_directions")
    with pytest.raises(ioc.NotIdentifiableError):
        _fit(ds, "oneshot", seed=0, certify=False)


# --------------------------------------------------------------------------------------------
# a state that records nothing but sensor noise: S's entries on it carry no information
# --------------------------------------------------------------------------------------------

A = np.array([[0.0, 1.0, 0.0], [-2.0, -0.5, 0.0], [0.0, 0.0, -1.0]])
B = np.array([[0.0], [1.0], [0.0]])
S = np.array([[2.0, 0.0, 0.5], [0.0, 1.0, 0.3], [0.5, 0.3, 1.0]])


def _silent_state_data(seed, level):
    """Three probed trajectories on which x3 (uncontrollable, starting at 0) stays at zero: its column is noise."""
    system, cost = ioc.LinearSystem(A, B), ioc.QuadraticCost(S, np.eye(1))
    rng = np.random.default_rng(seed)
    t = np.arange(0, 20.0001, 0.01)
    out = []
    for i, x0 in enumerate(([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.5, 0.0])):
        tr = ioc.simulate_trajectory(system, cost, x0, t, ioc.SinusoidProbe((0.7, 1.9, 4.1), 0.5, seed=10 * seed + i))
        scale = np.sqrt(np.mean(tr.X[:, :2] ** 2))  # one absolute sensor noise on every state
        X = tr.X + level * scale * rng.standard_normal(tr.X.shape)
        U = tr.U + level * np.sqrt(np.mean(tr.U ** 2)) * rng.standard_normal(tr.U.shape)
        xi = tr.xi + level * np.sqrt(np.mean(tr.xi ** 2)) * rng.standard_normal(tr.xi.shape)
        out.append(ioc.Trajectory(tr.t, X, U, tr.V, xi, name=tr.name))
    return ioc.Dataset(tuple(out)), system


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("method", ["oneshot", "hippocampal", "utility-ls", "sdp"])
def test_a_state_of_noise_alone_is_refused_or_answered_within_the_stated_precision(method, seed):
    ds, system = _silent_state_data(seed, 0.01)
    try:
        r = _fit(ds, method, seed=seed, system=system if method == "sdp" else None)
    except ioc.NotIdentifiableError:
        return
    error = np.linalg.norm(r.S - S) / np.linalg.norm(S)
    assert error <= WITHIN * r.certificate.precision["S"] or not r.success, (error, r.certificate.precision)


@pytest.mark.parametrize("method", ["oneshot", "hippocampal", "utility-ls"])
def test_noise_free_data_that_leave_a_direction_open_still_refuse(method):
    ds, _ = _silent_state_data(0, 0.0)
    with pytest.raises(ioc.NotIdentifiableError):
        _fit(ds, method, seed=0)


@pytest.mark.parametrize("noise", [0.0, 0.01])
@pytest.mark.parametrize("method", ["oneshot", "hippocampal"])
def test_unprobed_data_still_refuse(method, noise):
    data = ioc.get_scenario("f16-nondiagonal").dataset(seed=0, noise=noise)
    expert = ioc.Dataset([tr for tr in data if tr.V is None])
    with pytest.raises(ioc.NotPersistentlyExcitingError):
        _fit(expert, method, seed=0)


@pytest.mark.parametrize("method", ["oneshot", "hippocampal", "sdp"])
def test_a_weak_probe_whose_utility_rows_leave_the_cost_open_is_refused_or_answered_within_its_precision(method):
    # comparisons/silent_wrong.py's weak-probe case random-n6-m2-s9: the probe at 3 % of the scenario's, 1 % noise.
    # utility-ls refuses it (633 %); with the window equations' 9 weak directions kept oneshot had answered 567 %
    # off at a stated 96 %, certified
    from dataclasses import replace

    from ioc.data.scenarios import random_scenario

    sc = random_scenario(6, 2, 9, duration=8.0)
    specs = tuple(s if s.probe is None else replace(s, probe=replace(s.probe, amplitudes=np.asarray(
        s.probe.amplitudes, float) * 0.03)) for s in sc.specs)
    ds = replace(sc, specs=specs).dataset(9, noise=1e-2)
    try:
        r = _fit(ds, method, system=sc.system)
    except ioc.NotIdentifiableError:
        return
    c = np.trace(r.R) / np.trace(sc.cost.R)
    error = np.linalg.norm(r.S / c - sc.cost.S) / np.linalg.norm(sc.cost.S)
    assert error <= WITHIN * max(r.certificate.precision.values()) or not r.success, error


# --------------------------------------------------------------------------------------------
# the weakly excited plant of comparisons/false_alarms.py's seed 4: refusals that are right
# --------------------------------------------------------------------------------------------

#: random-n4-m1-s4 at 1 % noise, one draw per design and noise kind of comparisons/weak_excitation.py's datasets
#: (ioc's simulator). Most model-free fits refuse there, rightly (comparisons/weak_refusals.py, docs/design.md
#: §4.2): with every direction kept their answers state 100 % or more, or the data's own-noise Cramér–Rao bound
#: of S is of the order of S. What answers must be as good as it says: sdp's answer on ("own", "ar1", 2) is 2.4×
#: its stated precision off, so a precision statement 25 % shorter on weak designs fails here.
WEAK4 = [("long", "per-channel", 3), ("own", "ar1", 2), ("three-short", "white", 0)]


@pytest.mark.parametrize("design,kind,draw", WEAK4)
@pytest.mark.parametrize("method", ["oneshot", "hippocampal", "utility-ls", "sdp"])
def test_on_a_weakly_excited_plant_every_method_refuses_flags_or_answers_within_its_precision(method, design, kind,
                                                                                              draw):
    case = {"plant": "random", "pseed": 4, "gen": "ioc-sim", "design": design, "kind": kind, "level": 0.01,
            "draw": draw}
    ds, system, p = wx.dataset(case)
    try:
        r = _fit(ds, method, seed=draw, system=system if method == "sdp" else None)
    except ioc.NotIdentifiableError as exc:
        assert exc.exit_code == 3  # the refusal is "not identifiable" (exit 3), never a crash or a solver error
        return
    error = np.linalg.norm(r.S - p.S) / np.linalg.norm(p.S)
    # silent_wrong.py's rule: a certified, converged answer is within 3× of its stated precision
    assert error <= WITHIN * r.certificate.precision["S"] or not r.success, (error, r.certificate.precision)
