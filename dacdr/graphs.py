"""Directed communication graphs with leaders (Section II-B, IV-C of the paper).

Convention (docs/conventions.md, the graph): an edge ``[i, j]`` means agent ``i`` RECEIVES from agent
``j``; ``a_ij`` is its weight (1 by default).  With the leaders first the Laplacian is

.. math::

    \\mathcal{L} = \\begin{bmatrix} 0 & 0 \\\\ \\mathcal{L}_2 & \\mathcal{L}_1 \\end{bmatrix}
    \\qquad (1), (29)
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from dacdr.errors import GraphError, UnreachableError

__all__ = ["Digraph", "lemma2", "random_digraph", "GraphWarning", "named", "followers_are"]


class GraphWarning(UserWarning):
    """A graph that runs but is likely not what was meant (a leader no follower hears)."""


def _fmt(ids) -> str:
    ids = [int(i) for i in ids]
    return ", ".join(str(i) for i in ids)


def named(noun: str, ids) -> str:
    """``follower 12`` or ``followers 2, 4, 5`` (``noun`` singular): agents named in a message."""
    ids = list(ids)
    return f"{noun}{'' if len(ids) == 1 else 's'} {_fmt(ids)}"


def followers_are(ids) -> str:
    """``follower 12 is`` or ``followers 2, 4, 5 are``: the start of a sentence about them."""
    ids = list(ids)
    return f"{named('follower', ids)} {'is' if len(ids) == 1 else 'are'}"


@dataclass(frozen=True)
class Digraph:
    """A directed graph of leaders and followers, validated on construction.

    Parameters
    ----------
    leaders : sequence of int
        Agent ids of the leaders (no in-edges allowed).
    followers : sequence of int
        Agent ids of the followers.
    edges : sequence of (int, int)
        ``(receiver, sender)`` pairs.
    weights : sequence of float, optional
        One positive weight per edge; 1 when omitted.

    Raises
    ------
    GraphError
        Self-loops, edges into leaders, unknown agents, bad weights, duplicated
        edges, or followers that no leader reaches (Assumptions 1 and 4; not checked by
        ``from_edges(..., spanning_tree=False)``, for one mode of a switching schedule).
    """

    leaders: tuple[int, ...]
    followers: tuple[int, ...]
    edges: tuple[tuple[int, int], ...]
    weights: tuple[float, ...]

    @classmethod
    def from_edges(cls, leaders, edges, weights=None, followers=None, *, spanning_tree: bool = True) -> "Digraph":
        leaders = tuple(int(i) for i in leaders)
        edges = tuple((int(i), int(j)) for i, j in edges)
        if not leaders:
            raise GraphError("graph.leaders is empty: at least one leader is needed")
        if len(set(leaders)) != len(leaders):
            raise GraphError(f"graph.leaders has repeated ids: {list(leaders)}")
        if followers is None:
            ids = sorted({k for e in edges for k in e} - set(leaders))
            followers = tuple(ids)
        else:
            followers = tuple(int(i) for i in followers)
        if not followers:
            raise GraphError("the graph has no followers: add edges [receiver, sender] into followers")
        both = sorted(set(leaders) & set(followers))
        if both:
            raise GraphError(f"{named('agent', both)} " + ("is listed both as a leader and as a follower" if len(both) == 1
                                                           else "are listed both as leaders and as followers"))
        if weights is None:
            weights = (1.0,) * len(edges)
        else:
            weights = tuple(float(w) for w in weights)
            if len(weights) != len(edges):
                raise GraphError(
                    f"graph.weights has the wrong length; expected {len(edges)} (one per edge), got {len(weights)}")
            bad = [k for k, w in enumerate(weights) if not (w > 0) or not np.isfinite(w)]
            if bad:
                raise GraphError(
                    "graph.weights must be > 0; got " + ", ".join(f"{weights[k]} for edge {list(edges[k])}" for k in bad))
        known = set(leaders) | set(followers)
        self_loops = [i for i, j in edges if i == j]
        if self_loops:
            raise GraphError("self-loops are not allowed: edges into themselves at "
                             f"{named('agent', sorted(set(self_loops)))}")
        unknown = sorted({k for e in edges for k in e} - known)
        if unknown:
            which = [list(e) for e in edges if set(e) & set(unknown)]
            shown = ", ".join(str(e) for e in which[:4]) + (f" and {len(which) - 4} more" if len(which) > 4 else "")
            raise GraphError((f"an edge names agent {_fmt(unknown)}, which is neither a leader nor a follower"
                              if len(unknown) == 1 else
                              f"edges name agents {_fmt(unknown)}, which are neither leaders nor followers")
                             + f" (graph.edges {shown}, [receiver, sender])")
        into_leaders = sorted({i for i, _ in edges if i in set(leaders)})
        if into_leaders:
            bad_e = [list(e) for e in edges if e[0] in set(leaders)]
            raise GraphError(
                f"{named('leader', into_leaders)} {'has' if len(into_leaders) == 1 else 'have'} in-edges {bad_e}: "
                "leaders must not receive (Assumptions 1/4)")
        seen, dup = set(), []
        for e in edges:
            if e in seen:
                dup.append(list(e))
            seen.add(e)
        if dup:
            raise GraphError(f"edges are repeated: {dup}; give each [receiver, sender] once (use weights)")
        g = cls(leaders=tuple(sorted(leaders)), followers=tuple(sorted(followers)), edges=edges, weights=weights)
        if spanning_tree:
            g._check_reachable()
        return g

    # --- indexing -------------------------------------------------------------
    @property
    def n_leaders(self) -> int:
        return len(self.leaders)

    @property
    def n_followers(self) -> int:
        return len(self.followers)

    @property
    def agents(self) -> tuple[int, ...]:
        """All agent ids in ascending order (the order of logged arrays)."""
        return tuple(sorted(self.leaders + self.followers))

    @cached_property
    def _index(self) -> dict[int, int]:
        # position of each id in the ordering [leaders..., followers...]
        order = self.leaders + self.followers
        return {a: k for k, a in enumerate(order)}

    @cached_property
    def agent_order(self) -> np.ndarray:
        """Permutation mapping ascending-id positions to [leaders, followers] positions."""
        return np.array([self._index[a] for a in self.agents], dtype=int)

    # --- matrices --------------------------------------------------------------
    @cached_property
    def adjacency(self) -> sp.csr_matrix:
        """Adjacency a_ij over [leaders, followers] ordering, shape (n_agents, n_agents)."""
        n = self.n_leaders + self.n_followers
        rows = [self._index[i] for i, _ in self.edges]
        cols = [self._index[j] for _, j in self.edges]
        return sp.csr_matrix((np.array(self.weights), (rows, cols)), shape=(n, n))

    @cached_property
    def laplacian(self) -> sp.csr_matrix:
        """Laplacian L_ii = sum_j a_ij, L_ij = -a_ij over [leaders, followers]."""
        a = self.adjacency
        return (sp.diags(np.asarray(a.sum(axis=1)).ravel()) - a).tocsr()

    @cached_property
    def L1(self) -> sp.csr_matrix:
        """Follower block of the Laplacian, eq. (1)/(29), shape (N, N)."""
        M = self.n_leaders
        return self.laplacian[M:, M:].tocsr()

    @cached_property
    def L2(self) -> sp.csr_matrix:
        """Follower-from-leader block of the Laplacian, eq. (1)/(29), shape (N, M)."""
        M = self.n_leaders
        return self.laplacian[M:, :M].tocsr()

    @cached_property
    def in_degree(self) -> np.ndarray:
        """Weighted in-degree of each follower (diagonal of L1), shape (N,)."""
        return self.L1.diagonal().copy()

    def unreached(self) -> list[int]:
        """Followers no leader reaches along the edges j -> i (empty: a spanning tree)."""
        n = self.n_leaders + self.n_followers
        out = [[] for _ in range(n)]
        for (i, j) in self.edges:
            out[self._index[j]].append(self._index[i])
        seen = np.zeros(n, bool)
        stack = list(range(self.n_leaders))
        seen[stack] = True
        while stack:
            k = stack.pop()
            for r in out[k]:
                if not seen[r]:
                    seen[r] = True
                    stack.append(r)
        order = self.leaders + self.followers
        return [order[k] for k in range(self.n_leaders, n) if not seen[k]]

    def unheard_leaders(self) -> list[int]:
        """Leaders no follower hears (no edge from them): they take no part in the run."""
        senders = {j for _, j in self.edges}
        return [a for a in self.leaders if a not in senders]

    def _check_reachable(self) -> None:
        # Assumption 1 / 4: every follower is reachable from some leader along j -> i.
        lost = self.unreached()
        if lost:
            which = "the leader" if self.n_leaders == 1 else "any leader"
            raise UnreachableError(
                f"{followers_are(lost)} not reachable from {which} "
                f"(no directed spanning tree rooted at the leaders: Assumption {'1' if self.n_leaders == 1 else '4'})")

    @cached_property
    def containment_weights(self) -> np.ndarray:
        """W = -(L1')^{-1} L2' (Lemma 5), nonnegative with unit row sums, shape (N, M)."""
        W = -np.linalg.solve(self.L1.toarray(), self.L2.toarray()) if self.n_followers <= 2000 else \
            -sp.linalg.spsolve(self.L1.tocsc(), self.L2.toarray())
        return np.asarray(W).reshape(self.n_followers, self.n_leaders)

    def lemma2(self):
        """Graph constants of Lemma 2; see :func:`lemma2`."""
        return lemma2(self.L1)


def lemma2(L1):
    """Lemma 2: ``g = (L1^T)^{-1} 1``, ``G = diag(g)``, ``lambda_0 = lambda_min(G L1 + L1^T G)``.

    Parameters
    ----------
    L1 : (N, N) array or sparse matrix
        Nonsingular M-matrix (follower block of the Laplacian).

    Returns
    -------
    g : (N,) ndarray
    lambda0 : float
    """
    L1 = L1.toarray() if sp.issparse(L1) else np.asarray(L1, float)
    N = L1.shape[0]
    g = np.linalg.solve(L1.T, np.ones(N))
    Lhat = g[:, None] * L1 + L1.T * g[None, :]
    lam0 = float(np.linalg.eigvalsh(Lhat)[0])
    return g, lam0


def random_digraph(n_followers: int, *, extra_in_degree: int = 2, seed: int = 0, window: int | None = None) -> Digraph:
    """A random digraph with one leader (id 0) that satisfies Assumption 1.

    A random spanning tree rooted at the leader (each follower hears one earlier agent),
    plus ``extra_in_degree`` random extra in-edges per follower from other followers,
    so that directed cycles exist.  With ``window`` every sender is drawn among the
    ``window`` agents nearest in id (a formation where spacecraft hear their neighbours);
    without it senders are drawn from the whole fleet (an expander graph, the worst case
    for sparse factorisation).  Used by benchmarks and tests.
    """
    rng = np.random.default_rng(seed)
    edges = set()
    for i in range(1, n_followers + 1):
        lo = 0 if window is None else max(0, i - window)
        edges.add((i, int(rng.integers(lo, i))))
        for _ in range(extra_in_degree):
            if window is None:
                j = int(rng.integers(1, n_followers + 1))
            else:
                j = int(rng.integers(max(1, i - window), min(n_followers, i + window) + 1))
            if j != i:
                edges.add((i, j))
    return Digraph.from_edges([0], sorted(edges))
