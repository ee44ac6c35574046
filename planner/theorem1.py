"""The paper's Theorem 1 closed form, taken literally (and refused where it is wrong).

Kept apart from the solvers in :mod:`planner.stage_game` (which re-exports it): the edge-game
recursion never uses these formulas, it solves each stage exactly; this is the reference the
tests hold the paper's formulas against (see the errata in ``/work/shared/field-notes.md``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import GameError

__all__ = ["theorem1_policy"]


def theorem1_policy(S: Any, V_next: float) -> tuple[np.ndarray, np.ndarray, float]:
    """The paper's Theorem 1 closed form for one stage of the 2 x 2 edge-game, taken literally.

    With ``den = s11 - s12 - s21 + s22 - V_k``::

        y_k* = [(s22 - s21)/den, (s11 - s12 - V_k)/den]          Eq. (policy_def_L1)
        z_k* = [(s22 - s12)/den, (s11 - s21 - V_k)/den]          Eq. (policy_att_L1)
        V_{k-1} = V_k + (det S - s22 V_k)/den                    Eq. (V_k_recur_th1)

    These are the equalizer of the stage matrix ``S + V_k [[0, 1], [1, 1]]`` (Eq. V_k - lvl2); they
    are an equilibrium only when that matrix has no pure saddle point. Errata: the theorem claims
    them for every stage; they are wrong at saddle points (e.g. the last stage, ``V_K = 0``, with
    ``r1 >= 1``, where the attacker's optimal strategy is not even unique).

    Parameters
    ----------
    S : array_like, shape (2, 2)
        Stage cost; row 0 = D, row 1 = ND; column 0 = A, column 1 = NA.
    V_next : float
        ``V_k``, the value of the next stage (``V_K = 0``).

    Returns
    -------
    (y, z, value) : (numpy.ndarray, numpy.ndarray, float)
        ``y_k*``, ``z_k*`` and ``V_{k-1}``.

    Raises
    ------
    GameError
        If the stage matrix has a pure saddle point (ties within ``SADDLE_RTOL`` count), the
        denominator is zero or a probability falls outside [0, 1]: Theorem 1 does not apply.

    References
    ----------
    Paper, Theorem 1, Eqs. (policy_def_L1), (policy_att_L1), (V_k_recur_th1).
    """
    from .stage_game import SADDLE_RTOL, _entries2, _solve2

    s11, s12, s21, s22 = _entries2(S)
    V = float(V_next)
    if not math.isfinite(V):
        raise GameError(f"theorem1_policy: V_next must be finite, got {V_next!r}")
    a, b, c, d = s11, s12 + V, s21 + V, s22 + V
    _, _, _, kind = _solve2(a, b, c, d)
    if kind == 1:
        raise GameError(f"theorem1_policy: stage matrix S + V*D = [[{a:g}, {b:g}], [{c:g}, {d:g}]] "
                        "has a pure saddle point; Theorem 1 does not apply")
    den = s11 - s12 - s21 + s22 - V
    scale = max(1.0, abs(a), abs(b), abs(c), abs(d))
    if abs(den) <= SADDLE_RTOL * scale:
        raise GameError("theorem1_policy: zero denominator s11 - s12 - s21 + s22 - V_k; "
                        "Theorem 1 does not apply")
    y = np.array([(s22 - s21) / den, (s11 - s12 - V) / den])
    z = np.array([(s22 - s12) / den, (s11 - s21 - V) / den])
    if min(y.min(), z.min()) < 0.0 or max(y.max(), z.max()) > 1.0:
        raise GameError(f"theorem1_policy: probabilities y={y.tolist()}, z={z.tolist()} outside "
                        "[0, 1]; Theorem 1 does not apply")
    det = s11 * s22 - s12 * s21
    return y, z, V + (det - s22 * V) / den
