"""The paper's protocols written out again by the tests, in numpy over an agent axis, with their
Jacobians by hand: an oracle independent of controllers/paper.py (its equations, its compiled
code and its derived, complex-step Jacobians).

docs/conventions.md, the protocols' equations and §9: r_i = e_i - xi_i, beta_i = r_i^T P^-1 r_i,
  static    theta' = (A + cBK) theta + rho (1 + beta) BK r             (4)-(5)
  adaptive  theta' = (A + cBK) theta + (alpha + beta) BK r             (18), (20)
            alpha' = k r^T Gamma r - k sigma (alpha - b)              (19)
            b'     = f (alpha - b)                                      (21)
  lv        u_nom = (alpha + xi^T P^-1 xi) K xi,  alpha' = tau xi^T Gamma xi
  (7)       z' = S z + (S L - L A) xi - L B w, w = c K e (theta protocols) or e ([30]: its
            message is u_nom), u = u_nom - F (z + L xi); all off (z' = 0, u = u_nom) without it.
"""

from __future__ import annotations

import numpy as np


def _quad(v, M):
    return np.einsum("ka,ab,kb->k", v, M, v)


def equations(setup):
    return PaperEquations(setup)


class PaperEquations:
    def __init__(self, setup):
        p = setup.experiment.protocol
        self.kind, self.params = p.kind, p.params
        des, model = setup.design, setup.model
        self.A, self.B, self.K, self.Pinv, self.Gamma = model.A, model.B, des.K, des.Pinv, des.Gamma
        self.L, self.F, self.c, self.S = des.L, des.F, des.c, setup.S
        self.BK = self.B @ self.K
        self.Acl = self.A + self.c * self.BK
        self.M = self.S @ self.L - self.L @ self.A                    # (k, s, n)
        self.LB = self.L @ self.B
        self.observer = bool(self.params.get("observer", False))
        self.k_agents = setup.graph.n_followers
        self.slices = setup.protocol.layout.slices()
        self.p = setup.protocol.p

    def _per_agent(self, name):
        return np.broadcast_to(np.asarray(self.params[name], float), (self.k_agents,))

    # --------------------------------------------------------------- values
    def message(self, st, xi):
        if self.kind == "lv":
            return self._unom(st, xi) if self.observer else np.zeros((len(xi), 0))
        if self.kind == "none":
            return np.zeros((len(xi), 0))
        return st["theta"]

    def _unom(self, st, xi):
        return (st["alpha"] + _quad(xi, self.Pinv))[:, None] * (xi @ self.K.T)

    def control(self, st, xi, e):
        if self.kind == "none":
            return np.zeros((len(xi), self.B.shape[1]))
        u = self._unom(st, xi) if self.kind == "lv" else self.c * st["theta"] @ self.K.T
        if self.observer:
            u = u - (st["z"] + xi @ self.L.T) @ self.F.T
        return u

    def rates(self, st, xi, e):
        out = {}
        if self.kind in ("static", "adaptive"):
            r = e - xi
            beta = _quad(r, self.Pinv)
            gain = self.params["rho"] * (1.0 + beta) if self.kind == "static" else st["alpha"] + beta
            out["theta"] = st["theta"] @ self.Acl.T + gain[:, None] * (r @ self.BK.T)
            w = self.c * e @ self.K.T
            if self.kind == "adaptive":
                k, sg, f = self._per_agent("k"), self._per_agent("sigma"), self._per_agent("filter_rate")
                out["alpha"] = k * _quad(r, self.Gamma) - k * sg * (st["alpha"] - st["b"])
                out["b"] = f * (st["alpha"] - st["b"])
        elif self.kind == "lv":
            out["alpha"] = self._per_agent("tau") * _quad(xi, self.Gamma)
            w = e
        else:
            return out
        if self.observer:
            out["z"] = (np.matmul(self.S, st["z"][:, :, None])[:, :, 0] + np.matmul(self.M, xi[:, :, None])[:, :, 0]
                        - w @ self.LB.T)
        else:
            out["z"] = np.zeros_like(st["z"])
        return out

    # ------------------------------------------------------------ Jacobians
    def jacobians(self, st, xi, e):
        """Fq, Fxi, Fe, Uq, Uxi, Ue, Mq, Mxi in the protocol's packing (its states' order)."""
        k, n = xi.shape
        m, p, P = self.B.shape[1], self.p, e.shape[1]
        sl = self.slices
        J = {"Fq": np.zeros((k, p, p)), "Fxi": np.zeros((k, p, n)), "Fe": np.zeros((k, p, P)),
             "Uq": np.zeros((k, m, p)), "Uxi": np.zeros((k, m, n)), "Ue": np.zeros((k, m, P)),
             "Mq": np.zeros((k, P, p)), "Mxi": np.zeros((k, P, n))}
        if self.kind in ("static", "adaptive"):
            th = sl["theta"]
            r = e - xi
            beta = _quad(r, self.Pinv)
            if self.kind == "static":
                rho = self.params["rho"]
                gain, dgain = rho * (1.0 + beta), np.full(k, rho)
            else:
                gain, dgain = st["alpha"] + beta, np.ones(k)
            BKr, Pr = r @ self.BK.T, r @ self.Pinv
            D = gain[:, None, None] * self.BK + 2.0 * dgain[:, None, None] * BKr[:, :, None] * Pr[:, None, :]
            J["Fq"][:, th, th] = self.Acl
            J["Fe"][:, th, :] = D
            J["Fxi"][:, th, :] = -D
            J["Uq"][:, :, th] = self.c * self.K
            J["Mq"][:, :, th] = np.eye(n)
            if self.kind == "adaptive":
                a, b = sl["alpha"], sl["b"]
                kk, ks, f = self._per_agent("k"), self._per_agent("k") * self._per_agent("sigma"), \
                    self._per_agent("filter_rate")
                J["Fq"][:, th, a] = BKr
                dr = 2.0 * kk[:, None] * (r @ self.Gamma)
                J["Fe"][:, a, :] = dr
                J["Fxi"][:, a, :] = -dr
                J["Fq"][:, a, a], J["Fq"][:, a, b] = -ks, ks
                J["Fq"][:, b, a], J["Fq"][:, b, b] = f, -f
            if self.observer:
                z = sl["z"]
                J["Fq"][:, z, z] = self.S
                J["Fxi"][:, z, :] = self.M
                J["Fe"][:, z, :] = -self.c * self.LB @ self.K
        elif self.kind == "lv":
            a = sl["alpha"]
            gain = st["alpha"] + _quad(xi, self.Pinv)
            Kxi, Pxi = xi @ self.K.T, xi @ self.Pinv
            Nxi = gain[:, None, None] * self.K + 2.0 * Kxi[:, :, None] * Pxi[:, None, :]
            J["Fxi"][:, a, :] = 2.0 * self._per_agent("tau")[:, None] * (xi @ self.Gamma)
            J["Uq"][:, :, a] = Kxi
            J["Uxi"][:] = Nxi
            if self.observer:
                z = sl["z"]
                J["Mq"][:, :, a] = Kxi
                J["Mxi"][:] = Nxi
                J["Fq"][:, z, z] = self.S
                J["Fxi"][:, z, :] = self.M
                J["Fe"][:, z, :] = -self.LB
        if self.observer:
            z = sl["z"]
            J["Uq"][:, :, z] -= self.F
            J["Uxi"] -= self.F @ self.L
        return J
