"""Agent models ``x' = A x + B u + E d``, ``d' = S_i d`` and their assumptions.

Assumption 2 (harmonic exosystems), Assumption 3 (matching ``E = B F``) and the
stabilizability of (A, B) (Remark 3) are checked here with messages that say what
is wrong and how to fix it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dacdr.errors import ConfigError, DesignError, ModelError

__all__ = ["LinearModel", "hill", "matching_F", "check_exosystems", "check_stabilizable", "harmonic_S",
           "drawn_positions", "HILL_UNITS", "units", "model_names", "metric_units"]


@dataclass(frozen=True)
class LinearModel:
    """Agent dynamics ``x' = A x + B u + E d``.

    Attributes
    ----------
    A : (n, n) ndarray
    B : (n, m) ndarray
    E : (n, s) ndarray
    name : str
    """

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    name: str = "matrices"

    @classmethod
    def from_matrices(cls, A, B, E, *, name: str = "matrices", where: str = "dynamics") -> "LinearModel":
        A = _as_matrix(A, f"{where}.A")
        B = _as_matrix(B, f"{where}.B")
        E = _as_matrix(E, f"{where}.E")
        n = A.shape[0]
        if A.shape[1] != n:
            raise ConfigError(f"{where}.A must be square; got shape {A.shape}")
        if B.shape[0] != n:
            raise ConfigError(f"{where}.B has the wrong number of rows; expected {n} (rows of A), got {B.shape[0]}")
        if E.shape[0] != n:
            raise ConfigError(f"{where}.E has the wrong number of rows; expected {n} (rows of A), got {E.shape[0]}")
        return cls(A=A, B=B, E=E, name=name)

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def s(self) -> int:
        return self.E.shape[1]


#: the units of the plant's quantities in Hill's model: x (position and velocity), u (force per
#: mass) and d (a disturbance entering as u does); a model of your own's are those of its A, B, E
HILL_UNITS = {"x": "m, m/s", "u": "m/s^2", "d": "m/s^2"}


def units(model: str) -> dict:
    """``x``, ``u`` and ``d``'s unit in ``[dynamics] model`` (``hill``: :data:`HILL_UNITS`;
    ``matrices``: "units of x", ...), and ``error``, the unit of ||xi_i|| (the errors of
    ``summary.json``): positions and velocities together on the Hill model."""
    if model == "hill":
        return {**HILL_UNITS, "error": "m and m/s together"}
    return {"x": "units of x", "u": "units of u", "d": "units of d", "error": "units of x"}


def model_names(models) -> tuple[str, ...]:
    """The ``[dynamics] model`` names ``models`` (a name, or several), each once, sorted."""
    return tuple(sorted({models} if isinstance(models, str) else {str(m) for m in models})) or ("hill",)


def metric_units(models) -> dict:
    """``error`` (the unit of ||xi_i||) and ``u`` of runs of the ``[dynamics] model`` ``models`` (a
    name, or the names of several runs' models): that model's (:func:`units`), or where they are
    several, each model's named ("m and m/s together in hill; units of x in matrices"); and
    ``error_words`` and ``u_words``, the same in the words of a caption."""
    names = model_names(models)
    per = {m: units(m) for m in names}
    out = {key: per[names[0]][key] if len(names) == 1 else "; ".join(f"{per[m][key]} in {m}" for m in names)
           for key in ("error", "u")}
    hill = names == ("hill",)
    # the same in words, for a caption: what the error stacks, and what u is
    out["error_words"] = ("positions (m) and velocities (m/s) together" if hill else
                          f"every entry of x together ({out['error']})")
    out["u_words"] = out["u"] + (", an acceleration" if hill else "")
    return out


def drawn_positions(x, positions=None) -> np.ndarray:
    """Where a scene (Foxglove's, the video's) draws each agent: the entries ``positions`` of its
    state ``x`` (..., n) (``[dynamics] positions``, 1 to 3 of them) as x, y, z, the rest at 0;
    None: the first three (the position in m in Hill's model), zero-padded where n < 3, so that a
    1-D double integrator (p, v) is drawn in the x-y plane at (p, v, 0)."""
    x = np.asarray(x, float)
    cols = list(positions) if positions is not None else list(range(min(3, x.shape[-1])))
    if cols == [0, 1, 2]:
        return x[..., :3]
    out = np.zeros(x.shape[:-1] + (3,))
    out[..., :len(cols)] = x[..., cols]
    return out


def _as_matrix(value, key: str) -> np.ndarray:
    try:
        M = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{key} must be a matrix of numbers (nested lists of equal length); got {value!r:.80}") from None
    if M.ndim != 2 or M.size == 0:
        raise ConfigError(f"{key} must be a non-empty 2-D matrix (nested lists); got an array of shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ConfigError(f"{key} has non-finite entries")
    return M


def hill(eta0: float) -> LinearModel:
    """The Hill (Clohessy-Wiltshire) model of Section V.

    .. math::

        A = \\begin{bmatrix} 0 & I_3 \\\\ A_1 & A_2 \\end{bmatrix},\\;
        B = \\begin{bmatrix} 0 \\\\ I_3 \\end{bmatrix},\\;
        A_1 = \\mathrm{diag}(0, 3\\eta_0^2, -\\eta_0^2),\\;
        A_2 = \\begin{bmatrix} 0 & 2\\eta_0 & 0 \\\\ -2\\eta_0 & 0 & 0 \\\\ 0 & 0 & 0\\end{bmatrix}

    ``A1`` is kept in the paper's printed order ``diag(0, 3 eta0^2, -eta0^2)`` (the
    textbook CW order is ``diag(3 eta0^2, 0, -eta0^2)``; docs/conventions.md, the paper's example).  E puts the
    two disturbance channels on the first two accelerations.  State: position (m)
    then velocity (m/s) in the Hill frame; eta0 in rad/s; u in m/s^2 (force per mass).
    """
    eta0 = float(eta0)
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    A[3:, :3] = hill_A1(eta0)
    A[3:, 3:] = hill_A2(eta0)
    B = np.vstack([np.zeros((3, 3)), np.eye(3)])
    E = np.zeros((6, 2))
    E[3, 0] = 1.0
    E[4, 1] = 1.0
    return LinearModel(A=A, B=B, E=E, name="hill")


def hill_A1(eta0: float) -> np.ndarray:
    """Gravity-gradient block of the Hill model, paper's order (m/s^2 per m)."""
    return np.diag([0.0, 3.0 * eta0**2, -(eta0**2)])


def hill_A2(eta0: float) -> np.ndarray:
    """Coriolis block of the Hill model (m/s^2 per m/s)."""
    return np.array([[0.0, 2.0 * eta0, 0.0], [-2.0 * eta0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def matching_F(model: LinearModel, *, rtol: float = 1e-9) -> np.ndarray:
    """Solve ``E = B F`` (Assumption 3) and refuse E outside the range of B.

    Returns
    -------
    F : (m, s) ndarray
    """
    B, E = model.B, model.E
    F, *_ = np.linalg.lstsq(B, E, rcond=None)
    resid = np.linalg.norm(B @ F - E)
    if resid > rtol * max(1.0, np.linalg.norm(E)):
        raise ModelError(
            f"E is not in the range of B (matching condition E = B F, Assumption 3, fails: "
            f"||B F - E|| = {resid:.3g}); the disturbance must enter through the input channels")
    if np.linalg.matrix_rank(E) < E.shape[1]:
        raise ModelError(f"E must have full column rank (Lemma 3); rank {np.linalg.matrix_rank(E)} < {E.shape[1]} columns")
    return F


def harmonic_S(omega: float) -> np.ndarray:
    """``S = [[0, w], [-w, 0]]`` (Section V), w in rad/s."""
    return np.array([[0.0, float(omega)], [-float(omega), 0.0]])


def check_exosystems(S, followers, *, tol: float = 1e-9) -> None:
    """Assumption 2: the eigenvalues of each S_i are distinct and on the imaginary axis.

    Parameters
    ----------
    S : (N, s, s) ndarray
    followers : sequence of int
        Follower ids (for messages), ascending.
    """
    off, rep = [], []
    for Si, fid in zip(S, followers):
        lam = np.linalg.eigvals(Si)
        scale = max(1.0, np.max(np.abs(lam)))
        if np.max(np.abs(lam.real)) > tol * scale:
            off.append((fid, lam))
            continue
        if len(lam) > 1:
            dist = np.abs(lam[:, None] - lam[None, :])
            np.fill_diagonal(dist, np.inf)
            if np.min(dist) < 1e-7 * scale:
                rep.append((fid, lam))
    if off:
        raise DesignError(
            "Assumption 2 fails: S_i has eigenvalues off the imaginary axis for followers "
            + ", ".join(f"{f} ({np.round(l, 6).tolist()})" for f, l in off))
    if rep:
        raise DesignError(
            "Assumption 2 fails: S_i has repeated eigenvalues for followers "
            + ", ".join(f"{f} ({np.round(l, 6).tolist()})" for f, l in rep))


def check_stabilizable(model: LinearModel, *, tol: float = 1e-9) -> None:
    """PBH test: rank [A - lambda I, B] = n for every eigenvalue with Re(lambda) >= 0."""
    A, B = model.A, model.B
    n = A.shape[0]
    bad = []                           # (eigenvalue, rank of [A - lambda I, B]), each eigenvalue once
    for lam in np.linalg.eigvals(A):
        if lam.real >= -tol and not any(abs(lam - b) <= 1e-6 * max(1.0, abs(b)) for b, _ in bad):
            M = np.hstack([A - lam * np.eye(n), B])
            r = int(np.linalg.matrix_rank(M, tol=1e-8 * max(1.0, np.linalg.norm(M))))
            if r < n:
                bad.append((lam, r))
    if bad:
        said = ", ".join(f"lambda = {_eigenvalue(lam)} (rank {r} < n = {n})" for lam, r in bad)
        raise ModelError(
            f"(A, B) is not stabilizable: the modes at {said} cannot be moved by B (PBH test: rank [A - lambda I, B]), "
            "so the LMI (6) has no solution (Remark 3)")


def _eigenvalue(lam) -> str:
    """An eigenvalue as a user reads it: 1.0, or 0.0+2.0j."""
    lam = complex(np.round(lam, 6))
    return repr(lam.real + 0.0) if lam.imag == 0 else f"{lam.real + 0.0:g}{lam.imag:+g}j"
