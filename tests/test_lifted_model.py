"""Delays against the exact lifted model (../shared/notes/faults.md, Closed forms).

With a linear protocol (a protocol of your own: the static protocol (4) with a constant
coupling, ``experiments/robustness/protocols.py:ConstantGain``) on ``linear-sampled``, the
sampled loop with a delay of d periods is a linear time-invariant map on the state stacked
with the d delay buffers.  The map is built here independently of the code under test, from
the theory only:

* the plant's exact discretisation under held input, ``expm([[A, E, B], [0, S_i, 0], 0] h)``,
* the controllers' one-step map: the 2-stage Radau IIA method applied to the linear observer
  ODE with the inputs held is ``y1 = R(h M) y0`` on the state augmented with the inputs, with
  R the method's stability function, the (1, 2) Pade approximant
  ``R(Z) = (I - 2Z/3 + Z^2/6)^{-1} (I + Z/3)``,
* the buffers: messages theta_j of period k - d (``[network] delay``) or the relative states of
  period k - d (``[sensing] delay``).  Before the first message (or measurement) has arrived,
  the follower leaves the links out of its e and its xi (xi = 0 for a measurement delay), as
  the layers of ``dacdr.faults`` are documented to do.

The run must follow the recursion to 1e-9 relative over 20 s, and the map's spectral radius
(the closed loop, leader and disturbance set to zero) predicts the outcome: at the critical
delay d* (the first d with radius >= 1), d* - 1 periods converges and d* + 1 grows.
"""

import copy
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.linalg import expm

from dacdr.config import parse_experiment
from dacdr.runner import simulate
from dacdr.assembly import build_setup

pytestmark = pytest.mark.xdist_group("lifted_model")   # its module fixtures made once (on one pytest-xdist worker)

ROOT = Path(__file__).resolve().parents[1]
RATE = 25.0                      # Hz: the critical delays are a few periods, with clear margins either side
DMAX = 12


def _doc(kind: str, d: int, duration: float = 20.0) -> dict:
    doc = tomllib.loads((ROOT / "experiments" / "paper" / "case1.toml").read_text())
    del doc["protocol"]["kind"]
    doc["protocol"]["class"] = str(ROOT / "experiments" / "robustness" / "protocols.py") + ":ConstantGain"
    doc["experiment"].update(duration=duration, control_rate=RATE, physics_rate=RATE, log_rate=RATE)
    if d:
        doc["network" if kind == "message" else "sensing"] = {"delay": d / RATE}
    return doc


class Lifted:
    """The sampled loop of a setup with a message delay ``dm`` or a measurement delay ``ds``
    (periods), written from the theory: ``step(k, X)`` the recursion, ``closed()`` the map of
    the closed loop (k >= the delay, leader and disturbance zero)."""

    def __init__(self, setup, dm: int, ds: int):
        g, des = setup.graph, setup.design
        pr = SimpleNamespace(c=des.c, K=des.K, F=des.F, L=des.L, B=setup.model.B,
                             rho=setup.experiment.protocol.params["rho"])
        self.h = h = 1.0 / RATE
        A, B, E = setup.model.A, setup.model.B, setup.model.E
        self.N = N = g.n_followers
        self.L1, self.L2 = g.L1.toarray(), g.L2.toarray()
        self.Aff = np.diag(np.diag(self.L1)) - self.L1               # a_ij between followers
        self.a0 = -self.L2.sum(axis=1)                               # a_i0
        self.deg = np.diag(self.L1)
        self.dm, self.ds = dm, ds
        S = setup.S
        self.c, self.K, self.F, self.Lg = pr.c, pr.K, pr.F, pr.L
        rho, BK, LBK = pr.rho, pr.B @ pr.K, pr.L @ pr.B @ pr.K
        Acl = A + pr.c * BK
        # plant: x+ = Phi x + Gd_i d_i + Gu u;  d_i+ = expm(S_i h) d_i
        self.Phi = expm(A * h)
        M = np.zeros((9, 9))
        M[:6, :6], M[:6, 6:] = A, B
        self.Gu = expm(M * h)[:6, 6:]
        self.Gd, self.Sd = [], []
        for i in range(N):
            M = np.zeros((8, 8))
            M[:6, :6], M[:6, 6:], M[6:, 6:] = A, E, S[i]
            Ex = expm(M * h)
            self.Gd.append(Ex[:6, 6:])
            self.Sd.append(Ex[6:, 6:])

        def radau(Z):
            eye = np.eye(len(Z))
            return np.linalg.solve(eye - 2.0 * Z / 3.0 + Z @ Z / 6.0, eye + Z / 3.0)

        # controllers: q = [theta (6), z (2)], inputs v = [xi (6), inbox (6)]; the degree of e_i
        # depends on which links it hears: full (deg_i) or only its leader's (a_i0)
        self.ctl = {}
        for which, dg in (("full", self.deg), ("leader", self.a0)):
            for i in range(N):
                Jq = np.zeros((8, 8))
                Jq[:6, :6] = Acl + rho * dg[i] * BK                  # theta' = Acl th + rho BK (deg th - inbox - xi)
                Jq[6:, :6] = -pr.c * dg[i] * LBK                     # z' = S z + M xi - c LBK (deg th - inbox)
                Jq[6:, 6:] = S[i]
                Jv = np.zeros((8, 12))
                Jv[:6, :6] = Jv[:6, 6:] = -rho * BK
                Jv[6:, :6] = S[i] @ pr.L - pr.L @ A
                Jv[6:, 6:] = pr.c * LBK
                Maug = np.zeros((20, 20))
                Maug[:8, :8], Maug[:8, 8:] = Jq, Jv
                R = radau(h * Maug)[:8]
                self.ctl[which, i] = (R[:, :8], R[:, 8:])

    def sizes(self):
        N = self.N
        return [("xF", (N, 6)), ("xL", (1, 6)), ("d", (N, 2)), ("theta", (N, 6)), ("z", (N, 2)),
                ("tbuf", (self.dm, N, 6)), ("xbuf", (self.ds, N, 6))]

    def unpack(self, X):
        out, o = {}, 0
        for name, shp in self.sizes():
            size = int(np.prod(shp))
            out[name] = X[o:o + size].reshape(shp)
            o += size
        return out

    def pack(self, **parts):
        return np.concatenate([np.asarray(parts[name], float).reshape(-1) for name, _ in self.sizes()])

    def step(self, k: int, X) -> np.ndarray:
        s = self.unpack(X)
        xF, xL, d, th, z = s["xF"], s["xL"], s["d"], s["theta"], s["z"]
        xi_now = self.L1 @ xF + self.L2 @ xL
        early_msg = k < self.dm                          # no message has arrived yet: links left out
        if self.ds:
            xi = s["xbuf"][-1] if k >= self.ds else np.zeros_like(xi_now)
        elif early_msg:
            xi = self.a0[:, None] * (xF - xL)            # only the leader's edge
        else:
            xi = xi_now
        inbox = np.zeros_like(th) if early_msg else self.Aff @ (s["tbuf"][-1] if self.dm else th)
        u = th @ (self.c * self.K).T - (z + xi @ self.Lg.T) @ self.F.T
        xF1 = xF @ self.Phi.T + u @ self.Gu.T + np.stack([self.Gd[i] @ d[i] for i in range(self.N)])
        q1 = np.stack([self.ctl["leader" if early_msg else "full", i][0] @ np.concatenate([th[i], z[i]])
                       + self.ctl["leader" if early_msg else "full", i][1] @ np.concatenate([xi[i], inbox[i]])
                       for i in range(self.N)])
        tbuf = np.concatenate([th[None], s["tbuf"][:-1]]) if self.dm else s["tbuf"]
        xbuf = np.concatenate([xi_now[None], s["xbuf"][:-1]]) if self.ds else s["xbuf"]
        return self.pack(xF=xF1, xL=xL @ self.Phi.T, d=np.stack([self.Sd[i] @ d[i] for i in range(self.N)]),
                         theta=q1[:, :6], z=q1[:, 6:], tbuf=tbuf, xbuf=xbuf)

    def matrix(self, k: int) -> np.ndarray:
        """The recursion's matrix at period k (for k past the delay: the LTI map)."""
        dim = sum(int(np.prod(s)) for _, s in self.sizes())
        eye = np.eye(dim)
        return np.stack([self.step(k, eye[j]) for j in range(dim)], axis=1)

    def spectral_radius(self) -> float:
        """Of the closed loop (leader and disturbance, which evolve on their own, left out)."""
        Phi = self.matrix(max(self.dm, self.ds))
        keep = np.concatenate([np.full(int(np.prod(s)), name not in ("xL", "d")) for name, s in self.sizes()])
        return float(np.max(np.abs(np.linalg.eigvals(Phi[np.ix_(keep, keep)]))))


def _radius(kind: str, d: int) -> float:
    setup = build_setup(parse_experiment(_doc(kind, d, duration=1.0)).resolve(plant="linear-sampled"))
    return Lifted(setup, d if kind == "message" else 0, d if kind == "measurement" else 0).spectral_radius()


@pytest.fixture(scope="module")
def critical():
    """d* for each kind of delay from the lifted model (None where every delay up to DMAX is stable),
    and the radii from no delay up to d* + 1 (all DMAX + 1 where none is unstable)."""
    out = {}
    for kind in ("message", "measurement"):
        radii, d_star = [], None
        for d in range(DMAX + 1):
            radii.append(_radius(kind, d))
            if d_star is None and radii[-1] >= 1.0:
                d_star = d
            if d_star is not None and d == d_star + 1:      # what the tests read: past it, larger models only
                break
        out[kind] = (d_star, radii)
    return out


def _run(kind: str, d: int):
    setup = build_setup(parse_experiment(_doc(kind, d)).resolve(plant="linear-sampled"))
    out, info = simulate(setup)
    assert info["diverged"] is None
    return setup, out


@pytest.mark.parametrize("kind", ["message", "measurement"])
def test_the_run_follows_the_exact_lifted_model(kind, critical):
    """Without delay, at the critical delay and two periods past it (growing), the run's states and
    observer states theta and z agree with the recursion X(k+1) = Phi X(k) to 1e-9 relative over
    20 s (500 periods), from the same initial state, the startup (before the first message or
    measurement) included (measured: 3e-15 to 2e-14)."""
    d_star = critical[kind][0]
    assert d_star is not None, f"every {kind} delay up to {DMAX} periods is stable: see test_critical_delay"
    for d in (0, d_star, d_star + 2):
        setup, out = _run(kind, d)
        lift = Lifted(setup, d if kind == "message" else 0, d if kind == "measurement" else 0)
        ini = setup.initial
        lead = np.isin(setup.graph.agents, setup.graph.leaders)
        X = lift.pack(xF=ini["x"][~lead], xL=ini["x"][lead], d=ini["d"], theta=ini["theta"], z=ini["z"],
                      tbuf=np.zeros((lift.dm, lift.N, 6)), xbuf=np.zeros((lift.ds, lift.N, 6)))
        Phi = lift.matrix(max(lift.dm, lift.ds))
        rec = []
        for k in range(len(out["t"])):
            rec.append(lift.unpack(X))
            X = lift.step(k, X) if k < max(lift.dm, lift.ds) else Phi @ X
        xi_meas = out.get("xi_measured", out["xi"])
        got = {"xF": out["x"][:, ~lead], "theta": out["theta"], "z": out["dhat"] - xi_meas @ setup.design.L.T}
        for name, run in got.items():
            ref = np.stack([r[name] for r in rec])
            err = np.max(np.abs(run - ref)) / np.max(np.abs(ref))
            assert err < 1e-9, (kind, d, name, err)


def test_critical_delay(critical):
    """The spectral radius of the lifted closed loop predicts the outcome: with d* - 1 periods of
    delay the run's consensus error falls over 20 s, with d* + 1 it grows.  (Delaying only the
    neighbours' messages can leave a loop stable at every delay; this protocol's high-gain observer
    is not: its message delay is critical at a period or two.  Where a kind of delay is stable up to
    DMAX periods the test says so and checks the other.)"""
    checked = []
    for kind in ("message", "measurement"):
        d_star, radii = critical[kind]
        if d_star is None:
            print(f"{kind} delay: the lifted model is stable at every delay up to {DMAX} periods "
                  f"(largest radius {max(radii):.6f})")
            continue
        assert d_star >= 1 and radii[d_star - 1] < 1.0 < radii[d_star + 1], (kind, radii)
        err = {}
        for d in (d_star - 1, d_star + 1):
            _, out = _run(kind, d)
            e = np.linalg.norm(out["xi"].reshape(len(out["t"]), -1), axis=1)
            err[d] = (e[int(5 * RATE)], e[-1])
        assert err[d_star - 1][1] < 0.2 * err[d_star - 1][0], (kind, err)        # converges
        assert err[d_star + 1][1] > 5.0 * err[d_star + 1][0], (kind, err)        # grows
        checked.append(kind)
    assert "measurement" in checked
