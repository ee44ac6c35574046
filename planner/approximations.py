"""The paper's analytic (Prop. 1) and approximate (Prop. 2) edge-game values, and the exact one.

All three use the normalised 2 x 2 stage cost of Eq. (S_mat_parameterized) with ``s11 = 1``::

    S = [[1, 1], [r1, r2]],   r1 = s21/s11 >= 1,   0 <= r2 = s22/s11 < 1,

(values for another ``s11 > 0`` are ``s11`` times these; Eq. (V_rec_s22_0) as printed multiplies
the whole right-hand side by ``s11``, which is only consistent for ``s11 = 1``).

Errata found while reproducing the appendix (see also ``/work/shared/field-notes.md``):

- The continuous limit of Eq. (V_rec_s22_0) is Eq. (V_k_cont_form),
  ``dV/dk = (c - r2 V)/(V - c)`` with ``c = r2 - r1``. The proof integrates it with the boundary
  value ``V(K_e) = 1`` (not the recursion's ``V_K = 0``; ``1`` is ``V_{K-1}``), so Prop. 1 is the
  continuous game shifted by one stage. We keep that boundary value by default (it is what the
  paper states): then Prop. 1 over-estimates small K (+45..+99 % at K = 1). ``boundary=
  "recursion"`` uses ``V(K_e - 1) = 1`` instead: a lower bound within 4 % for every K.
- For ``r2 > 0`` the exact integral is ``G(V) = K_e - k`` with
  ``G(V) = (V - 1)/r2 - c (r2 - 1) log(|r2 V - c| / r1) / r2^2``; Prop. 1 prints ``-G(V) = K_e - k``
  (the sign of the left-hand side is flipped; likewise the appendix's Eq. V_k_cf_r2). The paper's
  form has no root ``V >= 1`` for ``K_e > k``; its largest root is below the terminal value and
  decreases with the number of stages, contradicting the recursion. ``form="paper"`` evaluates it
  literally (largest real root); ``form="corrected"`` (default) solves ``G(V) = K_e - k``.
- Prop. 2 adds ``r2 (K_e - k)`` to the ``r2 = 0`` solution. For ``r2 > 0`` the exact value grows
  like ``r2 K + O(log K)`` (the corrected Prop. 1), so the ``sqrt(2 r1 K)`` part over-counts by a
  relative ``~ sqrt(2 r1 / K) / r2``: +12..+69 % for 10 <= K <= 100 and still +1.7..+17 % at
  K = 10^4 (1 <= r1 <= 10, 0.1 <= r2 <= 0.8). For ``r2 = 0`` Props. 1 and 2 coincide and
  are within 0.2 % for K >= 100. (Measured tables: ``tests/test_approximations.py``.)

References
----------
Banik & Bopardikar, Eq. (S_mat_parameterized), Eq. (V_rec_s22_0), Proposition 1
(Eq. V_2p_cf_final; appendix Eqs. V_k_cont_form, V_k_cf_int, V_k_cf_eq, V_k_cf_r2),
Proposition 2 (Eq. V_approx; appendix Eqs. V_form_approx, V_approx_r2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._lazy import optimize
from .edge_game import edge_game_values
from .errors import GameError

__all__ = ["prop1_value", "prop2_value", "recursion_value", "approximation_errors",
           "ApproximationErrors"]


def _params(r1: Any, r2: Any, stages: Any, k: Any) -> tuple[float, float, float]:
    try:
        r1, r2, K, k = float(r1), float(r2), float(stages), float(k)
    except (TypeError, ValueError):
        raise GameError(f"r1, r2, stages, k must be real numbers, got {(r1, r2, stages, k)!r}") \
            from None
    if not all(math.isfinite(x) for x in (r1, r2, K, k)):
        raise GameError(f"r1, r2, stages, k must be finite, got {(r1, r2, K, k)}")
    if not r1 >= 1.0:
        raise GameError(f"r1: Propositions 1-2 assume r1 = s21/s11 >= 1, got {r1}")
    if not 0.0 <= r2 < 1.0:
        raise GameError(f"r2: Propositions 1-2 assume 0 <= r2 = s22/s11 < 1, got {r2}")
    if not 0.0 <= k <= K:
        raise GameError(f"k: must satisfy 0 <= k <= stages, got k={k}, stages={K}")
    return r1, r2, K - k


def _sqrt_form(r1: float, T: float) -> float:
    """``-r1 + sqrt(r1^2 + 2 r1 T + 2 r1 + 1)`` = the paper's ``r2 = 0`` solution, T = K_e - k."""
    return -r1 + math.sqrt(r1 * r1 + (2.0 * r1 * T + 2.0 * r1 + 1.0))


def prop1_value(r1: float, r2: float, stages: float, k: float = 0.0, *,
                form: str = "corrected", boundary: str = "paper") -> float:
    """Proposition 1: the continuous-limit value ``V_k`` of the normalised edge-game.

    ``r2 = 0``: ``V_k = -r1 + sqrt(r1^2 + 2 r1 K_e + 2 r1 (1 - k) + 1)`` (both forms).
    ``r2 > 0``: ``V_k`` solves the implicit equation by :func:`scipy.optimize.brentq`:

    - ``form="corrected"``: ``(V - 1)/r2 - c (r2 - 1) log(|r2 V - c|/r1)/r2^2 = K_e - k`` (the
      integral of Eq. V_k_cont_form with ``V(K_e) = 1``; unique root ``V >= 1``);
    - ``form="paper"``: Eq. (V_2p_cf_final) as printed,
      ``c (r2 - 1) log(|r2 V - c|/r1)/r2^2 - (V - 1)/r2 = K_e - k`` (largest real root; at most
      1, see the module errata).

    Parameters
    ----------
    r1, r2 : float
        ``s21/s11 >= 1`` and ``0 <= s22/s11 < 1`` (``s11 = 1``); ``c = r2 - r1``.
    stages : float
        ``K_e`` (a real number is accepted: this is a continuous limit).
    k : float
        Stage, ``0 <= k <= K_e``; ``k = 0`` gives the edge-game value ``V_0``.
    form : {"corrected", "paper"}
    boundary : {"paper", "recursion"}
        ``"paper"``: ``V(K_e) = 1`` as in the proof. ``"recursion"``: ``V(K_e - 1) = 1``, the
        recursion's own last-but-one value (``V_{K-1} = s11``), i.e. ``K_e - k`` is replaced by
        ``K_e - k - 1`` (needs ``k <= K_e - 1``); measured to be a lower bound on the exact value
        (as the proposition's label ``lowerboundV`` suggests), within 4 % for every K.

    Returns
    -------
    float

    Raises
    ------
    GameError
        Parameters outside ``r1 >= 1``, ``0 <= r2 < 1``, ``0 <= k <= K_e`` or unknown ``form``.

    References
    ----------
    Paper, Proposition 1, Eq. (V_2p_cf_final); appendix Eqs. (V_k_cont_form), (V_k_cf_r2).
    """
    if form not in ("corrected", "paper"):
        raise GameError(f"form: must be 'corrected' or 'paper', got {form!r}")
    if boundary not in ("paper", "recursion"):
        raise GameError(f"boundary: must be 'paper' or 'recursion', got {boundary!r}")
    r1, r2, T = _params(r1, r2, stages, k)
    if boundary == "recursion":
        if T < 1.0:
            raise GameError(f"k: boundary 'recursion' needs k <= stages - 1, got k={k}, "
                            f"stages={stages}")
        T -= 1.0
    if r2 == 0.0:
        return _sqrt_form(r1, T)
    if T == 0.0:
        return 1.0
    c = r2 - r1
    coef = c * (r2 - 1.0) / (r2 * r2)  # > 0 since c < 0 and r2 < 1
    pole = c / r2  # where r2 V - c = 0
    lin = (1.0 + r1 - r2) / r1

    def G(V: float) -> float:
        # (V - 1)/r2 - coef log|1 + x| with x = (r2 V - c)/r1 - 1 = r2 (V - 1)/r1, rearranged so
        # that the O(1/r2) terms cancel analytically (stable as r2 -> 0, where it tends to the
        # r2 = 0 solution): (V - 1)/r2 - coef x = lin (V - 1).
        x = r2 * (V - 1.0) / r1
        return lin * (V - 1.0) + coef * _x_minus_log1p(x)

    if form == "corrected":
        # G(1) = 0 and G'(V) = (V - c)/(r2 V - c) > 1 for V >= 1, so the root lies in [1, 1 + T]
        return optimize.brentq(lambda V: G(V) - T, 1.0, 1.0 + T, xtol=1e-14,
                      rtol=4 * np.finfo(float).eps)
    return _paper_root(lambda V: -G(V) - T, c, pole)


def _x_minus_log1p(x: float) -> float:
    """``x - log|1 + x|`` without cancellation for small ``|x|``."""
    if abs(x) < 1e-2:
        # x^2/2 - x^3/3 + x^4/4 - ...: 12 terms reach double precision for |x| < 1e-2
        return sum((-1.0) ** n * x ** n / n for n in range(2, 14))
    return x - math.log(abs(1.0 + x))


def _paper_root(f, c: float, pole: float) -> float:
    """Largest real root of ``f(V) = H(V) - T`` for the paper's literal Prop. 1 form (r2 > 0).

    ``H = -G`` increases on (pole, c) and decreases on (c, inf) with ``H(1) = 0``; so the largest
    root lies in [c, 1) if ``H(c) >= T``, else left of the pole (H falls from +inf to -inf there).
    """
    xtol = 1e-14
    if f(c) >= 0.0:
        return optimize.brentq(f, c, 1.0, xtol=xtol)
    lo = pole - 1.0
    while f(lo) < 0.0:
        lo = pole - 2.0 * (pole - lo)
    d = 1.0
    while True:  # approach the pole (f -> -inf) until f < 0
        d *= 0.5
        hi = pole - d * max(1.0, abs(pole))
        if hi == pole:
            return pole  # the root is within float resolution of the pole
        if f(hi) < 0.0:
            return optimize.brentq(f, lo, hi, xtol=xtol)


def prop2_value(r1: float, r2: float, stages: float, k: float = 0.0) -> float:
    """Proposition 2: ``V_k ~ -r1 + sqrt(r1^2 + 2 r1 K_e + 2 r1 (1 - k) + 1) + r2 (K_e - k)``.

    Parameters
    ----------
    r1, r2 : float
        ``r1 >= 1``, ``0 <= r2 < 1`` (``s11 = 1``).
    stages : float
        ``K_e``.
    k : float
        Stage, ``0 <= k <= K_e``.

    Returns
    -------
    float

    Raises
    ------
    GameError
        Parameters out of range.

    References
    ----------
    Paper, Proposition 2, Eq. (V_approx).
    """
    r1, r2, T = _params(r1, r2, stages, k)
    return _sqrt_form(r1, T) + r2 * T


def recursion_value(r1: float, r2: float, stages: int, *, method: str = "auto") -> float:
    """Exact ``V_0`` of the K-stage edge-game with ``S = [[1, 1], [r1, r2]]``.

    ``method="formula"`` iterates Eq. (V_rec_s22_0) with ``s11 = 1``,
    ``V_{k-1} = V_k + (r2 - r1 - r2 V_k)/(r2 - r1 - V_k)`` from ``V_K = 0``; for ``r1 >= 1`` and
    ``r2 < 1`` this is exact (the stage matrices have no saddle point once ``V_k > 0``, and at the
    last stage the formula gives the saddle value 1). ``method="game"`` solves the edge-game
    (:func:`planner.edge_game.edge_game_values`), exact for any ``r1, r2``. ``"auto"`` uses the
    formula in that range and the game otherwise.

    Parameters
    ----------
    r1, r2 : float
    stages : int
        K >= 1.
    method : {"auto", "formula", "game"}

    Returns
    -------
    float

    Raises
    ------
    GameError
        Bad ``stages``, ``method`` or non-finite ratios; ``"formula"`` outside its range.

    References
    ----------
    Paper, Eq. (V_rec_s22_0), Theorem 1 (Eq. V_k_recur_th1), Eq. (V_k - lvl1).
    """
    if method not in ("auto", "formula", "game"):
        raise GameError(f"method: must be 'auto', 'formula' or 'game', got {method!r}")
    if isinstance(stages, bool) or not isinstance(stages, (int, np.integer)) or stages < 1:
        raise GameError(f"stages: must be an integer >= 1, got {stages!r}")
    r1, r2 = float(r1), float(r2)
    if not (math.isfinite(r1) and math.isfinite(r2)):
        raise GameError(f"r1, r2 must be finite, got {(r1, r2)}")
    in_range = r1 >= 1.0 and r2 < 1.0
    if method == "formula" and not in_range:
        raise GameError(f"method 'formula': Eq. (V_rec_s22_0) needs r1 >= 1 and r2 < 1, got "
                        f"r1={r1}, r2={r2}")
    if method == "game" or not in_range:
        return float(edge_game_values([[1.0, 1.0], [r1, r2]], int(stages))[-1])
    V = 0.0
    c = r2 - r1
    for _ in range(int(stages)):
        V = V + (c - r2 * V) / (c - V)
    return V


@dataclass(frozen=True)
class ApproximationErrors:
    """Exact and approximate ``V_0`` for several K (one recursion pass).

    Attributes
    ----------
    stages : numpy.ndarray of int
    exact, prop1, prop2 : numpy.ndarray
        ``V_0`` from the recursion, Prop. 1 (corrected form) and Prop. 2.
    prop1_error, prop2_error : numpy.ndarray
        Relative errors ``approx/exact - 1``.
    """

    stages: np.ndarray
    exact: np.ndarray
    prop1: np.ndarray
    prop2: np.ndarray
    prop1_error: np.ndarray
    prop2_error: np.ndarray


def approximation_errors(r1: float, r2: float, stages: Any) -> ApproximationErrors:
    """Relative errors of Props. 1 and 2 against the exact recursion for each K in ``stages``.

    Parameters
    ----------
    r1, r2 : float
    stages : sequence of int
        Each K >= 1.

    Returns
    -------
    ApproximationErrors

    Raises
    ------
    GameError
        Bad parameters.

    References
    ----------
    Paper, Fig. 2(d) (percentage error of Eq. V_approx against Eq. V_rec_s22_0).
    """
    Ks = np.asarray(stages)
    if Ks.ndim != 1 or Ks.size == 0 or Ks.dtype.kind not in "iu" or Ks.min() < 1:
        raise GameError(f"stages: must be a non-empty sequence of integers >= 1, got {stages!r}")
    _params(r1, r2, 0.0, 0.0)
    exact = edge_game_values([[1.0, 1.0], [float(r1), float(r2)]], int(Ks.max()))[Ks]
    p1 = np.array([prop1_value(r1, r2, int(K)) for K in Ks])
    p2 = np.array([prop2_value(r1, r2, int(K)) for K in Ks])
    return ApproximationErrors(stages=Ks.astype(np.int64), exact=exact, prop1=p1, prop2=p2,
                               prop1_error=p1 / exact - 1.0, prop2_error=p2 / exact - 1.0)
