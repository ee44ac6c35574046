"""The secure mixed route of a roadmap: edge-games -> meta-game -> one result object.

``solve(roadmap)`` is the planner's front door. It solves one edge-game pass per distinct
stage-cost matrix (Eq. V_k - lvl1 / Theorem 1), builds the edge costs of Eq. (edge_weight)
(w_e if attacked, m_e otherwise), solves the meta-game (Eq. MGZS-sol) with the chosen solver and
Algorithm 1 as the baseline, and returns a :class:`SecureRoute` that can ``sample(rng)`` the path
to fly and serialise itself for ``secure-route plan --json``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from . import jsonio
from .costgraph import CostGraph
from .edge_game import EdgeGameResult, edge_game_table, solve_edge_game
from .meta_game import MetaGameResult, solve_meta_game
from .roadmap import Roadmap
from .roadmap_columns import integer_ids

__all__ = ["EdgeCosts", "SampledPath", "SecureRoute", "edge_costs", "seed_streams", "solve"]


def seed_streams(seed: int) -> tuple[np.random.SeedSequence, np.random.SeedSequence,
                                     np.random.SeedSequence]:
    """The three independent random streams of one sortie seed: (path, defender, attacker).

    ``plan --seed N``, ``export``, ``upload`` and ``fly --seed N`` all draw the path from the
    first stream, so the same seed names the same path everywhere; the scheduler's per-stage
    draws use the second, the attacker (unless given its own seed) the third.
    """
    return tuple(np.random.SeedSequence(int(seed)).spawn(3))  # type: ignore[return-value]


@dataclass(frozen=True, eq=False)
class EdgeCosts:
    """Per-edge costs of Eq. (edge_weight) and the edge-games they came from.

    Attributes
    ----------
    nominal : (E,) m_e = sum_k s^k_{ND,NA}
    attacked : (E,) w_e = V_0 of the edge's edge-game
    games : one entry per distinct stage-cost spec of the roadmap: an ``EdgeGameTable`` for a
        constant S (values for every K from one recursion pass) or an ``EdgeGameResult`` for a
        time-varying S^1..S^K.
    """

    nominal: np.ndarray
    attacked: np.ndarray
    games: tuple
    detections: int
    stop: str


@dataclass(frozen=True)
class SampledPath:
    """One path drawn from the secure mixed route: what the vehicle flies."""

    nodes: tuple           # node ids as in the roadmap file
    node_indices: tuple    # node indices
    edges: tuple           # edge indices, in flight order
    reversed: tuple        # per edge: flown from `head` to `tail` (undirected roadmaps)
    probability: float     # P(this path) under the defender's equilibrium mix
    route_index: int       # index into SecureRoute.routes


@dataclass(frozen=True, eq=False)
class SecureRoute:
    """The secure mixed route of a roadmap (the meta-game's equilibrium and its parts)."""

    roadmap: Roadmap
    costs: EdgeCosts
    meta: MetaGameResult

    # -- the answer -------------------------------------------------------------------------
    @property
    def value(self) -> float:
        """W_NE, the meta-game's equilibrium value (Eq. MGZS-sol)."""
        return float(self.meta.value)

    @property
    def solver(self) -> str:
        return self.meta.solver

    @property
    def heuristic_value(self) -> float:
        """L_SEA of Algorithm 1."""
        return float(self.meta.heuristic_value)

    @property
    def heuristic_path(self) -> tuple:
        return tuple(self.roadmap.node_ids[i] for i in self.meta.heuristic_path)

    @property
    def routes(self) -> list[tuple[tuple, float]]:
        """Paths (node ids) with their probabilities, most likely first."""
        ids = self.roadmap.node_ids
        out = [(tuple(ids[i] for i in p), float(q))
               for p, q in zip(self.meta.paths, self.meta.path_probabilities)]
        return sorted(out, key=lambda r: -r[1])

    @property
    def attacks(self) -> list[tuple[tuple, float]]:
        """Attack sets (tuples of (u, v) node-id pairs) with their probabilities."""
        out = [(tuple(self.roadmap.edge_nodes(e) for e in a), float(q))
               for a, q in zip(self.meta.attacks, self.meta.attack_probabilities)]
        return sorted(out, key=lambda r: -r[1])

    def edge_game(self, edge: int) -> EdgeGameResult:
        """The equilibrium of edge ``edge``'s edge-game: V_k, y_k*, z_k* for its K_e stages."""
        game = self.costs.games[int(self.roadmap.cost_index[edge])]
        if isinstance(game, EdgeGameResult):
            return game
        return game.result(int(self.roadmap.stages[edge]))

    # -- drawing the path to fly -------------------------------------------------------------
    def sample(self, rng: np.random.Generator | np.random.SeedSequence | int | None = None
               ) -> SampledPath:
        """Draw the path to fly from the defender's equilibrium mix (the secure mixed route).

        ``rng`` is a Generator or a SeedSequence; an int is a *sortie seed*: the path stream of
        :func:`seed_streams` is used, as ``fly --seed`` does.
        """
        if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
            rng = seed_streams(int(rng))[0]
        rng = np.random.default_rng(rng)
        probs = np.clip(np.asarray(self.meta.path_probabilities, dtype=float), 0.0, None)
        probs = probs / probs.sum()
        k = int(rng.choice(len(probs), p=probs))
        nodes = tuple(int(i) for i in self.meta.paths[k])
        edges = tuple(int(e) for e in self.meta.path_edges[k])
        rev = tuple(bool(int(self.roadmap.tail[e]) != nodes[j]) for j, e in enumerate(edges))
        return SampledPath(nodes=tuple(self.roadmap.node_ids[i] for i in nodes),
                           node_indices=nodes, edges=edges, reversed=rev,
                           probability=float(probs[k]), route_index=k)

    # -- serialisation (the `plan --json` contract) ------------------------------------------
    def to_dict(self, sample: SampledPath | None = None) -> dict[str, Any]:
        """The ``plan --json`` document (keys are a contract: scripts rely on them)."""
        out = self._document(sample)
        out["edges"] = [dict(zip(EDGE_JSON_KEYS, r))
                        for r in zip(*self._edge_columns(0, self.roadmap.n_edges, self._ids()))]
        return out

    def to_json(self, sample: SampledPath | None = None) -> bytes:
        """``to_dict`` as compact UTF-8 JSON (the pieces of :meth:`iter_json` joined)."""
        return b"".join(self.iter_json(sample))

    def iter_json(self, sample: SampledPath | None = None, *, chunk: int = 1 << 14):
        """``to_json`` in pieces: the document's head, its ``edges`` array ``chunk`` records at a
        time, its tail. Concatenated they are one JSON text, ``to_dict``'s; ``plan --json``
        writes them as they come, so a 10^6-node result (300 MB) is never built whole, and each chunk's
        records (typed msgspec records, gc-free, encoded in C) stay in the CPU's cache."""
        doc = self._document(sample)
        keys = list(doc)
        cut = keys.index("edges")
        head = jsonio.dumps({k: doc[k] for k in keys[:cut]})
        tail = jsonio.dumps({k: doc[k] for k in keys[cut + 1:]})
        yield head[:-1] + b',"edges":['
        for i, piece in enumerate(self._edge_records(chunk)):
            yield b"," + piece if i else piece
        yield b"]," + tail[1:]

    def _edge_records(self, chunk: int):
        """The ``edges`` records, encoded ``chunk`` at a time, without the array's brackets."""
        n, ids = self.roadmap.n_edges, self._ids()
        record = jsonio.record_type("Edge", EDGE_JSON_KEYS) if n >= jsonio.SMALL_ITEMS else None
        for a in range(0, n, chunk):
            cols = self._edge_columns(a, a + chunk, ids)
            if record is not None:
                rows = list(map(record, *cols))
            else:
                rows = [dict(zip(EDGE_JSON_KEYS, r)) for r in zip(*cols)]
            yield jsonio.dumps(rows, fast=record is not None)[1:-1]

    def _ids(self) -> np.ndarray | list:
        """The node ids for JSON: an int64 array when all are integers (gathered in numpy),
        else a list of plain Python values."""
        numbers = integer_ids(self.roadmap.node_ids)
        return numbers if numbers is not None else [_plain(x) for x in self.roadmap.node_ids]

    def _edge_columns(self, lo: int, hi: int, ids) -> tuple[list, ...]:
        """The values of edges ``lo:hi`` for :data:`EDGE_JSON_KEYS`, column by column: whole
        columns through tolist(), one pass in C instead of five numpy reads per edge."""
        rm = self.roadmap
        if isinstance(ids, np.ndarray):
            ends = [ids[x[lo:hi]].tolist() for x in (rm.tail, rm.head)]
        else:
            ends = [[ids[i] for i in x[lo:hi].tolist()] for x in (rm.tail, rm.head)]
        floats = (np.asarray(x, dtype=float)[lo:hi].tolist() for x in (
            self.costs.attacked, self.costs.nominal, self.meta.edge_usage,
            self.meta.attack_marginals))
        return (*ends, rm.stages[lo:hi].tolist(), *floats)

    def _document(self, sample: SampledPath | None) -> dict[str, Any]:
        rm = self.roadmap
        ids = rm.node_ids
        out: dict[str, Any] = {
            "roadmap": rm.name,
            "value": self.value,
            "solver": self.solver,
            "rounds": int(self.meta.rounds),
            "seconds": float(self.meta.seconds),
            "routes": [{"path": [_plain(n) for n in p], "probability": q} for p, q in self.routes],
            "attacks": [{"edges": [[_plain(u), _plain(v)] for u, v in a], "probability": q}
                        for a, q in self.attacks],
            "edges": None,            # filled by to_dict, streamed by iter_json
            "heuristic": {"path": [_plain(n) for n in self.heuristic_path],
                          "value": self.heuristic_value},
            "start": _plain(ids[rm.start]), "goal": _plain(ids[rm.goal]),
            "attack_budget": int(self.meta.budget),
            "detections": int(self.costs.detections), "stop": self.costs.stop,
        }
        if sample is not None:
            out["sample"] = [_plain(n) for n in sample.nodes]
        return out


#: the keys of each ``edges`` record of ``plan --json``, in order
EDGE_JSON_KEYS = ("from", "to", "stages", "attacked_cost", "nominal_cost", "use_probability",
                  "attack_probability")


def _plain(x):
    """numpy scalars -> Python scalars for JSON."""
    return x.item() if isinstance(x, np.generic) else x


def edge_costs(roadmap: Roadmap, *, detections: int | None = None,
               stop: str | None = None) -> EdgeCosts:
    """Edge costs w_e and m_e of Eq. (edge_weight) for every edge of ``roadmap``.

    One edge-game recursion pass (Eq. V_k - lvl1) per distinct constant stage-cost matrix gives
    V_0 for every K up to the largest K_e using it; a time-varying S^1..S^K is solved once per
    distinct spec.

    Raises
    ------
    GameError
        If a stage game is ill-posed.
    """
    L = int(roadmap.detections if detections is None else detections)
    stop = roadmap.stop if stop is None else stop
    E = roadmap.n_edges
    nominal = np.empty(E, dtype=float)
    attacked = np.empty(E, dtype=float)
    games: list = []
    stages = np.asarray(roadmap.stages, dtype=np.int64)
    cidx = np.asarray(roadmap.cost_index, dtype=np.int64)
    by_spec = np.argsort(cidx, kind="stable")          # the edges of spec c: one slice each
    cut = np.searchsorted(cidx[by_spec], np.arange(len(roadmap.stage_costs) + 1)).tolist()
    for c, spec in enumerate(roadmap.stage_costs):
        sel = by_spec[cut[c]:cut[c + 1]]
        S = np.asarray(spec, dtype=float)
        if S.ndim == 2:
            kmax = int(stages[sel].max()) if sel.size else 1
            table = edge_game_table(S, kmax, detections=L, stop=stop)
            games.append(table)
            attacked[sel] = np.asarray(table.values, dtype=float)[stages[sel]]
            nominal[sel] = stages[sel] * S[-1, -1]
        else:
            game = solve_edge_game(S, S.shape[0], detections=L, stop=stop)
            games.append(game)
            attacked[sel] = game.value
            nominal[sel] = S[:, -1, -1].sum()
    return EdgeCosts(nominal=nominal, attacked=attacked, games=tuple(games), detections=L,
                     stop=stop)


def solve(roadmap: Roadmap, *, solver: str = "auto", budget: int | None = None,
          detections: int | None = None, stop: str | None = None,
          tol: float = 1e-9) -> SecureRoute:
    """Secure mixed route of ``roadmap``: the meta-game equilibrium (Eq. MGZS-sol).

    Parameters
    ----------
    roadmap : Roadmap
    solver : {"auto", "enumerate", "flow", "parametric", "double-oracle", "algorithm1"}
        ``enumerate`` is the paper's path enumeration (small roadmaps only), ``flow`` the
        polynomial flow LP, ``parametric`` the parametric min-cost flow (every ``w_e >= m_e``),
        ``double-oracle`` the other scaling exact solver, ``algorithm1`` the paper's heuristic
        (Algorithm 1, not an equilibrium). ``auto`` picks an exact one (see
        :func:`planner.meta_game.solve_meta_game`).
    budget : attack budget B (edges the attacker may attack); default: the roadmap's.
    detections, stop : edge-game options (default: the roadmap's).

    Returns
    -------
    SecureRoute
    """
    costs = edge_costs(roadmap, detections=detections, stop=stop)
    B = int(roadmap.attack_budget if budget is None else budget)
    graph = CostGraph(n_nodes=roadmap.n_nodes, tail=np.asarray(roadmap.tail),
                      head=np.asarray(roadmap.head), nominal=costs.nominal,
                      attacked=costs.attacked, directed=bool(roadmap.directed),
                      source=int(roadmap.start), target=int(roadmap.goal),
                      node_names=roadmap.node_ids)
    meta = solve_meta_game(graph, solver=solver, budget=B, tol=tol)
    return SecureRoute(roadmap=roadmap, costs=costs, meta=meta)
