import numpy as np
import pytest

from dacdr.config import load_experiment
from dacdr.design import check_lmi, design, solve_lmi
from dacdr.errors import DesignError
from dacdr.graphs import Digraph
from dacdr.models import LinearModel, check_exosystems, harmonic_S, hill, matching_F
from dacdr.assembly import build_design

# Section V, printed
K_PAPER = np.array([[-0.6596, 0.0013, 0, -1.9789, 0, 0],
                    [-0.0013, -0.6596, 0, 0, -1.9789, 0],
                    [0, 0, -0.6596, 0, 0, -1.9789]])
GAMMA_PAPER = np.array([[0.4351, 0, 0, 1.3053, 0.0026, 0],
                        [0, 0.4351, 0, -0.0026, 1.3053, 0],
                        [0, 0, 0.4351, 0, 0, 1.3053],
                        [1.3053, -0.0026, 0, 3.9159, 0, 0],
                        [0.0026, 1.3053, 0, 0, 3.9160, 0],
                        [0, 0, 1.3053, 0, 0, 3.9159]])
FIG1 = [[1, 0], [1, 5], [2, 5], [3, 1], [3, 2], [4, 3], [5, 4]]


def test_paper_P_gives_printed_K_and_Gamma(paper_dir):
    exp = load_experiment(paper_dir / "case1.toml")
    _, _, _, des = build_design(exp)
    assert des.P_source == "experiment file"
    # K rounds to the printed values, every entry to 4 decimals
    np.testing.assert_array_equal(np.round(des.K, 4) + 0.0, K_PAPER)
    # Gamma to 4 digits (docs/conventions.md, the paper's example): half a unit of the 4th decimal or of the 4th significant
    # digit.  The 3.9159/3.9160 entries come out 3.91603 from the printed (rounded) P; the paper
    # itself prints 3.9160 for one of the three entries that symmetry makes equal.
    np.testing.assert_allclose(des.Gamma, GAMMA_PAPER, rtol=5e-5, atol=5e-5)
    np.testing.assert_allclose(des.g, [5, 10, 9, 17, 16])
    assert round(des.lambda0, 4) == 1.7919
    assert round(des.rho_min, 4) == 31.2517        # the printed bound, with c = 14/17


def test_solver_P_is_positive_definite_and_satisfies_lmi():
    model = hill(0.001)
    c = 14 / 17
    P = solve_lmi(model, c)
    # independent check: eigenvalues straight from numpy
    assert np.min(np.linalg.eigvalsh(P)) >= 1 - 1e-6                  # the scale fixed by P >= I
    M = model.A @ P + P @ model.A.T - 2 * c * model.B @ model.B.T
    assert np.max(np.linalg.eigvalsh(M)) < -1e-3
    des = design(model, Digraph.from_edges([0], FIG1), c=c)
    assert des.checks["lmi"]["passed"]
    np.testing.assert_allclose(des.K, -model.B.T @ np.linalg.inv(P), rtol=1e-10, atol=1e-12)
    # Gamma = K^T K by definition
    np.testing.assert_allclose(des.Gamma, des.K.T @ des.K, rtol=1e-10, atol=1e-12)


def test_observer_gain_and_matching():
    model = hill(0.001)
    F = matching_F(model)
    np.testing.assert_allclose(F, [[1, 0], [0, 1], [0, 0]], atol=1e-14)
    des = design(model, Digraph.from_edges([0], FIG1), c=1.0, mu=2.5)
    np.testing.assert_allclose(des.L, 2.5 * model.E.T)
    np.testing.assert_allclose(des.LE, 2.5 * np.eye(2))


def test_E_outside_range_of_B_refused():
    m = hill(0.001)
    E = np.zeros((6, 2)); E[0, 0] = 1; E[4, 1] = 1        # a position channel: not matched
    with pytest.raises(DesignError, match="E is not in the range of B"):
        matching_F(LinearModel(m.A, m.B, E))


def test_not_stabilizable_refused():
    A = np.array([[1.0, 0.0], [0.0, -1.0]])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(DesignError, match=r"not stabilizable: the modes at lambda = 1.0 \(rank 1 < n = 2\) cannot "
                                          r"be moved by B \(PBH test: rank \[A - lambda I, B\]\)"):
        design(LinearModel(A, B, B.copy()), Digraph.from_edges([0], [[1, 0]]), c=1.0)
    # a planar double integrator moved along x alone: its eigenvalue 0 (four times) said once, with the
    # rank of [A, B]: 3 (A's two rows of velocities, and B)
    Z, I2 = np.zeros((2, 2)), np.eye(2)
    A = np.block([[Z, I2], [Z, Z]])
    B = np.array([[0.0], [0.0], [1.0], [0.0]])
    assert np.linalg.matrix_rank(np.hstack([A, B])) == 3
    with pytest.raises(DesignError, match=r"the modes at lambda = 0.0 \(rank 3 < n = 4\) cannot be moved by B"):
        design(LinearModel(A, B, B.copy()), Digraph.from_edges([0], [[1, 0]]), c=1.0)


def test_given_P_failing_lmi_refused():
    m = hill(0.001)
    with pytest.raises(DesignError, match=r"P does not satisfy the LMI \(6\)"):
        design(m, Digraph.from_edges([0], FIG1), c=0.8, P=np.eye(6))


def test_exosystem_assumption2():
    check_exosystems(np.array([harmonic_S(1.0), harmonic_S(2.0)]), [1, 2])
    with pytest.raises(DesignError, match="off the imaginary axis for followers 2"):
        check_exosystems(np.array([harmonic_S(1.0), [[-1.0, 1.0], [-1.0, 0.0]]]), [1, 2])
    with pytest.raises(DesignError, match="repeated eigenvalues for followers 1"):
        check_exosystems(np.array([harmonic_S(0.0)]), [1])
