import numpy as np
import pytest

from dacdr.errors import GraphError
from dacdr.graphs import Digraph, lemma2, random_digraph

FIG1 = [[1, 0], [1, 5], [2, 5], [3, 1], [3, 2], [4, 3], [5, 4]]


def test_fig1_laplacian_is_the_papers_L1():
    g = Digraph.from_edges([0], FIG1)
    L1 = np.array([[2, 0, 0, 0, -1], [0, 1, 0, 0, -1], [-1, -1, 2, 0, 0], [0, 0, -1, 1, 0], [0, 0, 0, -1, 1]])
    np.testing.assert_array_equal(g.L1.toarray(), L1)          # (32)
    np.testing.assert_array_equal(g.L2.toarray().ravel(), [-1, 0, 0, 0, 0])


def test_lemma2_paper_values():
    g, lam0 = Digraph.from_edges([0], FIG1).lemma2()
    np.testing.assert_allclose(g, [5, 10, 9, 17, 16], rtol=1e-12)
    assert round(lam0, 4) == 1.7919
    # the definition itself: G L1 + L1^T G >= lambda0 I with equality at the minimum
    L1 = Digraph.from_edges([0], FIG1).L1.toarray()
    Lhat = np.diag(g) @ L1 + L1.T @ np.diag(g)
    assert np.min(np.linalg.eigvalsh(Lhat - lam0 * np.eye(5))) > -1e-12


def test_weights_scale_the_laplacian():
    w = [2.0, 1.0, 1.0, 0.5, 1.0, 1.0, 3.0]
    g = Digraph.from_edges([0], FIG1, weights=w)
    assert g.L1[0, 0] == 3.0 and g.L1[3, 2] == -1.0 and g.L1[4, 4] == 3.0
    gv, lam0 = lemma2(g.L1)
    np.testing.assert_allclose(g.L1.toarray().T @ gv, np.ones(5))


def test_containment_weights_nonnegative_unit_rows():
    edges = [[3, 0], [3, 8], [4, 1], [4, 3], [5, 2], [5, 4], [6, 3], [6, 5], [7, 6], [7, 1], [8, 7], [8, 2]]
    g = Digraph.from_edges([0, 1, 2], edges)
    W = g.containment_weights
    assert W.shape == (6, 3)
    assert np.all(W >= -1e-15)
    np.testing.assert_allclose(W.sum(axis=1), 1.0, rtol=1e-12)   # Lemma 5


def test_random_digraph_satisfies_assumption1():
    g = random_digraph(200, seed=3)
    assert g.n_followers == 200
    gv, lam0 = g.lemma2()
    assert lam0 > 0 and np.all(gv > 0)


@pytest.mark.parametrize("kw, match", [
    (dict(leaders=[0], edges=[[1, 0], [2, 3], [3, 2]]), r"followers 2, 3 are not reachable from the leader"),
    (dict(leaders=[0], edges=[[1, 0], [0, 1]]), r"leader 0 has in-edges \[\[0, 1\]\]"),
    (dict(leaders=[0], edges=[[1, 0], [1, 1]]), r"self-loops are not allowed: edges into themselves at agent 1$"),
    (dict(leaders=[0], edges=[[1, 0], [2, 7]], followers=[1, 2]), r"agent 7, which is neither a leader nor a follower"),
    (dict(leaders=[0], edges=[[1, 0], [2, 1]], weights=[1.0]), r"graph.weights has the wrong length; expected 2 .* got 1"),
    (dict(leaders=[0], edges=[[1, 0], [2, 1]], weights=[1.0, 0.0]), r"graph.weights must be > 0; got 0.0 for edge \[2, 1\]"),
    (dict(leaders=[0], edges=[[1, 0], [1, 0]]), r"edges are repeated"),
    (dict(leaders=[0, 1], edges=[[2, 0], [3, 4], [4, 3]]), r"followers 3, 4 are not reachable from any leader"),
])
def test_graph_errors_name_the_agents(kw, match):
    with pytest.raises(GraphError, match=match):
        Digraph.from_edges(**kw)
