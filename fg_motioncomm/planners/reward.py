"""Reward of the belief MDP (Sec. V-A-2, eqs. 26-27): the drop in log class entropy.

``Reward(b, b') = l(H[M | b]) - l(H[M | b'])`` with ``l = log`` and the entropy in nats (eq. 26).
With ``l = log`` a step that halves the entropy earns ``log 2`` whether the entropy was 1 or 0.01,
so the reward is not discounted as the belief sharpens (the paper's reason for ``log``), and the
rewards of a path telescope: ``sum_k r_k = log H(b_0) - log H(b_d)``.

The entropy of a near-certain belief tends to 0 and ``log 0 = -inf``, so both entropies are
floored at ``floor`` (:data:`~fg_motioncomm.belief.ENTROPY_FLOOR` = 1e-12 nats by default, see
``docs/planners.md``): a path's return is then at most ``log(log M / floor)`` (about 27.7 for
M = 3) and a belief already below the floor earns nothing more.

This is the numpy definition, used by the numpy twin of Algorithm 2
(:func:`fg_motioncomm.planners.belief_mdp.sample_transition`, ``BeliefMDP(..., backend="numpy")``);
the compiled planners use :func:`fg_motioncomm.planners._kernels.reward_kernel`, the same formula,
equal to it bit for bit (``tests/test_planners.py``).
"""

from __future__ import annotations

import math

from fg_motioncomm.belief import ENTROPY_FLOOR, GaussianMixtureBelief


def log_entropy_reward(h: float, h_next: float, floor: float = ENTROPY_FLOOR) -> float:
    """Eq. 27 with ``l = log``: ``log max(h, floor) - log max(h_next, floor)``.

    Parameters
    ----------
    h, h_next : float
        Class entropies (nats) of ``b`` and ``b'``, eq. 26.
    floor : float
        Entropy floor (nats), > 0.

    Returns
    -------
    float
        Positive exactly when the floored entropy drops, 0 when it is unchanged (computed as
        ``log1p((a - b) / b)``, whose sign is that of ``a - b`` in floating point too).
    """
    if not floor > 0.0:
        raise ValueError(f"floor: must be positive, got {floor!r}")
    a = max(float(h), floor)
    b = max(float(h_next), floor)
    return math.log1p((a - b) / b)


def entropy_reward(
    belief: GaussianMixtureBelief, next_belief: GaussianMixtureBelief, floor: float = ENTROPY_FLOOR
) -> float:
    """:func:`log_entropy_reward` of two beliefs' class entropies."""
    return log_entropy_reward(belief.entropy, next_belief.entropy, floor)
