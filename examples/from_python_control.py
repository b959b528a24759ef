"""From python-control to ioc: design an LQR, simulate it, recover its cost, compare the methods.

    python examples/from_python_control.py

A quarter-car active suspension (states: body travel, body speed, wheel travel, wheel speed;
input: the actuator force). python-control designs the LQR and simulates the closed loop with a
probing force added to the controller's; ioc reads the simulation as it comes (python-control's
names, its ``TimeResponseData``, its ``StateSpace``) and recovers the weights.

Names: ioc's ``S`` (state weight, as in the paper) is python-control's ``Q``; ioc's ``P`` (the
Riccati solution) is python-control's ``S``. ``ioc.QuadraticCost(Q=...)``, ``result.Q`` and
``ioc.lqr(plant, Q, R)`` take python-control's names where a python-control user writes them.
"""

import warnings

import control
import numpy as np

import ioc

# --- the plant and its LQR, in python-control ----------------------------------------------------------------------
ms, mu, ks, kt, cs = 250.0, 35.0, 16000.0, 160000.0, 1000.0  # body and wheel mass, springs, damper
A = np.array([[0, 1, 0, 0], [-ks / ms, -cs / ms, ks / ms, cs / ms], [0, 0, 0, 1],
              [ks / mu, cs / mu, -(ks + kt) / mu, -cs / mu]])
B = np.array([[0.0], [1 / ms], [0.0], [-1 / mu]])
plant = control.ss(A, B, np.eye(4), 0)
Q, R = np.diag([1e3, 1.0, 1e2, 1.0]), np.array([[1e-4]])
K, S, E = control.lqr(plant, Q, R)

# --- simulate: the closed loop u = v - K x, driven by a known probe v (forced_response) -----------------------------
loop = control.ss(A - B @ K, B, np.eye(4), 0)
t = np.linspace(0.0, 2.0, 2001)
rng = np.random.default_rng(1)
runs = []
for x0 in ([0.05, 0.0, 0.01, 0.0], [-0.02, 0.3, 0.0, -1.0]):
    v = sum(a * np.sin(w * t + rng.uniform(0, 2 * np.pi)) for a, w in ((40.0, 7.0), (25.0, 23.0), (15.0, 61.0)))
    runs.append((control.forced_response(loop, t, v, X0=x0), v))

# --- into ioc: a response with its roles stated, or a DataFrame in python-control's names --------------------------
trajectories: list[ioc.Trajectory] = []
for resp, v in runs:
    X, U = resp.states.T, (v - K @ resp.states).T
    xi = np.einsum("ki,ij,kj->k", X, Q, X) + np.einsum("ki,ij,kj->k", U, R, U)  # the measured stage cost
    trajectories.append(ioc.Trajectory.from_response(resp, gain=K, xi=xi, name=f"run{len(trajectories)}"))


def measured(tr, level=1e-3):
    """The trajectory as sensors would record it: 0.1 % noise on the states, the force and the cost."""
    def noisy(a):
        return a + level * a.std(axis=0) * rng.standard_normal(a.shape)

    return ioc.Trajectory(tr.t, noisy(tr.X), noisy(tr.U), tr.V, noisy(tr.xi), name=tr.name)


data = ioc.Dataset([measured(tr) for tr in trajectories], system=plant)  # a StateSpace is a system too
print(data)

resp, v = runs[0]
frame = resp.to_pandas().rename(columns={"u[0]": "v[0]"})  # the loop's input is the probe
frame["u[0]"] = (v - K @ resp.states)[0]                     # the force the actuator applied
frame["xi"] = trajectories[0].xi
print("DataFrame columns:", list(frame.columns))
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always", ioc.DataWarning)
    from_frame = ioc.Dataset(frame)                          # y[0]..y[3] are no data of ours: ignored, with a note
print("note:", caught[0].message)
print(from_frame)

# --- fit: forced_response holds its input piecewise linear between samples (hold="foh") ----------------------------
result = ioc.fit(data, "oneshot", hold="foh", uncertainty="auto")
print(result.summary())
print("success:", result.success, "| status:", result.status)
print("recovered Q (ioc's S), relative error:", f"{np.linalg.norm(result.Q - Q) / np.linalg.norm(Q):.2e}")

# the recovered cost's gain, in python-control's convention: K, S, E
K_fit, S_fit, E_fit = ioc.lqr(plant, result.Q, result.R)
print("gain error against control.lqr:", f"{ioc.gain_error(K_fit, K):.2e}")
lower, upper = result.conf_int()["R"]
print(f"R = {result.R[0, 0]:.4e}, 95 % interval [{lower[0, 0]:.4e}, {upper[0, 0]:.4e}]")

# --- compare the methods on the same data, against the truth -------------------------------------------------------
with warnings.catch_warnings():
    warnings.simplefilter("ignore", ioc.IOCWarning)  # each method's warnings are in the table's rows
    comparison = ioc.compare(data, ["oneshot", "utility-ls", "sdp"], truth={"S": Q, "R": R, "K": K}, hold="foh",
                             uncertainty="linearized")
print(comparison.table())
