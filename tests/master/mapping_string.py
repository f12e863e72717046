"""Two small linear solvers for the mapping's convergence test (imported by name).

``Sleepers`` (upper, X-T): n masses m at x_i = (i - (n-1)/2) L under a load moving at
speed v, P_i(t) = P exp(-((x_i - x0 - v t)/a)^2) downward, each on a ballast
spring-damper (k, d) to the ground point below it::

    m q_i'' = f_i - P_i(t),   f_i = k (q_g,i - q_i) + d (dq_g,i - dq_i)

(f on the ground, positive downward: compression); outputs ``ballast_force`` and
``sleeper_motion``; declares its points as its interface (kind "sleeper").

``String`` (lower, X-T): a taut string on a viscoelastic foundation under the ballast
forces, rho u_tt = T u_xx - k_f u - c_f u_t - sum_i f_i delta(x - x_i), in linear
finite elements of size h with lumped mass on x in [-X, X] (free ends), nodes at j h
(``offset``: at (j + 1/2) h, each sleeper between two). Its coupling points are its
nodes with |x| <= ``coupled``, which it declares as its own interface:
the master spreads the sleepers' forces onto them with the linear mapping's W^T — the
finite-element load vector of point forces, W holding the elements' shape functions at
the sleepers — and carries their motion back with W, the finite-element solution at the
sleepers. At h = L with ``coupled`` the sleepers' span its points are the sleepers' (no
mapping); every h is a Galerkin discretisation of the same continuum.

Both integrate a macro step with ``microsteps`` steps of classical RK4, the inputs
evaluated at each stage time.
"""

from __future__ import annotations

import math

import numpy as np
from railcosim.protocol.solver import (
    Capabilities,
    ConfigureResult,
    Interface,
    OutputInfo,
    Solver,
    StepResult,
)

__all__ = ["SLEEPERS", "STRING", "Sleepers", "String"]

SLEEPERS = {"n": 11, "spacing": 0.6, "mass": 150.0, "k": 2.5e7, "d": 4e4,
            "load": 5e4, "speed": 20.0, "width": 1.0, "x0": -4.0, "microsteps": 8}
STRING = {"h": 0.6, "half_length": 6.0, "coupled": 3.0, "tension": 1e7, "rho": 2000.0,
          "k_f": 5e7, "c_f": 5e4, "microsteps": 8, "offset": False}


def _caps(role: str) -> Capabilities:
    return Capabilities(name=f"string-test-{role}", version="0", coupling={"x-t": (role,)},
                        input_orders=(0, 1, 2), rollback=False)


def _points(x: np.ndarray, kind: str, spacing: float, element=None) -> Interface:
    return Interface(np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]), kind, spacing,
                     element or {})


def _rk4(rhs, t: float, y: np.ndarray, H: float, m: int) -> np.ndarray:
    dt = H / m
    for j in range(m):
        s = t + j * dt
        k1 = rhs(s, y)
        k2 = rhs(s + dt / 2, y + dt / 2 * k1)
        k3 = rhs(s + dt / 2, y + dt / 2 * k2)
        k4 = rhs(s + dt, y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return y


class Sleepers(Solver):
    CAPABILITIES = _caps("upper")

    def _configure_impl(self, model, coupling):
        p = {**SLEEPERS, **model}
        self.p = p
        n = int(p["n"])
        self.x = (np.arange(n) - (n - 1) / 2.0) * p["spacing"]
        outs = {"ballast_force": OutputInfo((n,), "N"),
                "sleeper_motion": OutputInfo((n, 2), "m, m/s")}
        return ConfigureResult(n, outs, self.x.copy(), interface=_points(
            self.x, "sleeper", p["spacing"], {"stiffness": p["k"], "damping": p["d"]}))

    def _force(self, y: np.ndarray, gm: np.ndarray) -> np.ndarray:
        n = self.x.size
        return self.p["k"] * (gm[:, 0] - y[:n]) + self.p["d"] * (gm[:, 1] - y[n:])

    def _outputs(self, gm: np.ndarray) -> dict[str, np.ndarray]:
        n = self.x.size
        return {"ballast_force": self._force(self.y, gm),
                "sleeper_motion": np.column_stack([self.y[:n], self.y[n:]])}

    def _initialize_impl(self, t0):
        self.y = np.zeros(2 * self.x.size)
        return self._outputs(np.zeros((self.x.size, 2)))

    def _step_impl(self, t, H, inputs):
        p, n, signal = self.p, self.x.size, inputs["ground_motion"]

        def rhs(s, y):
            load = p["load"] * np.exp(-(((self.x - p["x0"] - p["speed"] * s) / p["width"]) ** 2))
            return np.concatenate([y[n:], (self._force(y, signal.evaluate(s)) - load)
                                   / p["mass"]])

        self.y = _rk4(rhs, t, self.y, H, int(p["microsteps"]))
        return StepResult(self._outputs(signal.evaluate(t + H)))


class String(Solver):
    CAPABILITIES = _caps("lower")

    def _configure_impl(self, model, coupling):
        p = {**STRING, **model}
        self.p = p
        h = float(p["h"])
        half = round(p["half_length"] / h)
        if p["offset"]:  # nodes at (j + 1/2) h: every sleeper between two
            self.nodes = (np.arange(-half, half) + 0.5) * h
        else:
            self.nodes = np.arange(-half, half + 1) * h
        share = np.full(self.nodes.size, h)
        share[[0, -1]] = h / 2  # lumped: each node carries half its elements
        self.mass = p["rho"] * share
        self.k_f, self.c_f = p["k_f"] * share, p["c_f"] * share
        self.coupled = np.nonzero(np.abs(self.nodes) <= p["coupled"] + 1e-9 * h)[0]
        x = self.nodes[self.coupled]
        n = x.size
        outs = {"ground_motion": OutputInfo((n, 2), "m, m/s")}
        # The highest frequency of the mesh: RK4 is kept at omega dt <= 2 (stable below 2.8).
        self.omega = math.sqrt(4 * p["tension"] / (p["rho"] * h * h) + p["k_f"] / p["rho"])
        return ConfigureResult(n, outs, x.copy(), interface=_points(x, "node", h))

    def _accel(self, u, v, load):
        T, h = self.p["tension"], self.p["h"]
        lap = np.zeros_like(u)
        d = np.diff(u) * (T / h)  # the force each element pulls its ends with
        lap[:-1] += d
        lap[1:] -= d
        f = lap - self.k_f * u - self.c_f * v
        f[self.coupled] -= load  # the ballast force, positive downward
        return f / self.mass

    def _outputs(self):
        n = self.nodes.size
        c = self.coupled
        return {"ground_motion": np.column_stack([self.y[:n][c], self.y[n:][c]])}

    def _initialize_impl(self, t0):
        self.y = np.zeros(2 * self.nodes.size)
        return self._outputs()

    def _step_impl(self, t, H, inputs):
        n, signal = self.nodes.size, inputs["ballast_force"]

        def rhs(s, y):
            return np.concatenate([y[n:], self._accel(y[:n], y[n:], signal.evaluate(s))])

        m = max(int(self.p["microsteps"]), math.ceil(self.omega * H / 2.0))
        self.y = _rk4(rhs, t, self.y, H, m)
        return StepResult(self._outputs(), microsteps=m)
