"""Evaluation metrics of Sec. VI-B (Fig. 6, 7), pure functions on arrays: no I/O, no estimator.

Per episode and step ``k = 0 .. K`` (``k = 0``: the belief right after initialisation):

- classification error ``1 - P(m_true)`` (Fig. 6, left) and the entropy of the class
  distribution in nats (eq. 26, :func:`fg_motioncomm.belief.entropy_from_log_weights`; Fig. 6, right);
- attitude error: the angle of ``R_true^T R_est`` in degrees, and position error: the distance
  between true and estimated receiver position divided by the initial distance of the robots
  (Fig. 7). The estimate is the mean of the most probable hypothesis (``CONVENTIONS.md``).

Per arm (one policy x estimator x world over ``N`` paired episodes), :func:`arm_metrics` gives
the fields of an arm of ``fgmc-summary/1``: per-step mean and standard error of the four series,
the median planning time per action, the share of steps without an observation, the decoding
accuracy, the steps to a decision and how often it was wrong, and a calibration table.

Definitions where the spec leaves a choice (tested in ``tests/test_experiment.py``):

- standard error of the mean: ``std(ddof=1) / sqrt(N)``; 0 for ``N = 1``;
- decision: the first step ``k >= 0`` whose MAP probability is *strictly* above the threshold
  (0.95). The median counts episodes without a decision as infinitely late; it is ``None`` when
  more than half never decide. For an even ``N`` with exactly half never deciding, the two
  middle values are the latest decision and "never"; the median is then the lower one (the
  latest decision), so that ``None`` means exactly "more than half never decide";
- wrong-decision share: among the episodes that decided, the share whose MAP class at the
  decision step was not the true class (``None`` if no episode decided);
- calibration: the MAP probability of every belief ``k = 0 .. K`` of every episode, in
  :data:`CALIBRATION_BINS` equal bins on ``[0, 1]`` (the last bin includes 1); per non-empty bin
  the count, the mean predicted probability and the observed frequency of the MAP class being
  the true one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array, rotation_angle_between

#: A decision is taken when the MAP class's probability first exceeds this.
DECISION_THRESHOLD = 0.95
#: Number of equal-width bins of the calibration table on [0, 1].
CALIBRATION_BINS = 10


# ----------------------------------------------------------------------------- per episode


def class_error(weights: ArrayLike, true_index: int) -> Array:
    """Classification error ``1 - P(m_true)`` per step.

    Parameters
    ----------
    weights : array-like, shape (K + 1, M)
        Class probabilities after each step.
    true_index : int
        Index of the true class.

    Returns
    -------
    ndarray, shape (K + 1,)
    """
    w = np.asarray(weights, dtype=float)
    return 1.0 - w[:, int(true_index)]


def pose_error_series(true_states: ArrayLike, map_means: ArrayLike) -> tuple[Array, Array]:
    """Attitude error (deg) and normalised position error of an episode (Fig. 7).

    Parameters
    ----------
    true_states : array-like, shape (K + 1, 9)
        True joint states ``(omega, t, x)`` after each step (rad, m, m).
    map_means : array-like, shape (K + 1, 9)
        Mean of the most probable hypothesis after each step.

    Returns
    -------
    attitude_deg : ndarray, shape (K + 1,)
        Angle of ``R_true^T R_est`` (deg).
    position : ndarray, shape (K + 1,)
        ``|t_true - t_est| / d0`` with ``d0 = |x_0 - t_0|`` the true initial distance (m / m).
    """
    S = np.asarray(true_states, dtype=float)
    mu = np.asarray(map_means, dtype=float)
    d0 = float(np.linalg.norm(S[0, 6:9] - S[0, 3:6]))
    att = np.degrees(rotation_angle_between(S[:, 0:3], mu[:, 0:3]))
    pos = np.linalg.norm(S[:, 3:6] - mu[:, 3:6], axis=1) / d0
    return att, pos


def decision_step(weights: ArrayLike, threshold: float = DECISION_THRESHOLD) -> int | None:
    """First step whose MAP probability exceeds ``threshold``, or ``None``.

    Parameters
    ----------
    weights : array-like, shape (K + 1, M)
    threshold : float

    Returns
    -------
    int or None
        ``k`` in ``0 .. K``.
    """
    p = np.asarray(weights, dtype=float).max(axis=1)
    hits = np.flatnonzero(p > threshold)
    return int(hits[0]) if hits.size else None


@dataclass(frozen=True)
class Decision:
    """A decoded message: the class the final belief settled on.

    Attributes
    ----------
    class_name : str
        The decided class (the final belief's most probable class).
    class_index : int
        Its index in the codebook's class order.
    probability : float
        Its final probability, above the threshold.
    step : int
        The step from which the belief named this class with a probability above the threshold
        at every step to the end (``0 .. K``; 0 = right after initialisation).
    """

    class_name: str
    class_index: int
    probability: float
    step: int


def final_decision(
    weights: ArrayLike, class_names: Sequence[str], threshold: float = DECISION_THRESHOLD
) -> Decision | None:
    """The decision of an episode's final belief, or ``None`` when it is undecided.

    Decided means the final MAP class's probability exceeds ``threshold`` (the predicate of
    :func:`decision_step`); the verdict comes from the posterior alone, never from the truth.

    Parameters
    ----------
    weights : array-like, shape (K + 1, M)
        Class probabilities after each step.
    class_names : sequence of str, length M
    threshold : float
        Decision threshold on the MAP probability, in ``(0, 1)``.

    Returns
    -------
    Decision or None
    """
    w = np.asarray(weights, dtype=float)
    m = int(np.argmax(w[-1]))
    p = w[:, m]
    held = (p > threshold) & (w.argmax(axis=1) == m)
    if not held[-1]:
        return None
    broken = np.flatnonzero(~held)
    step = int(broken[-1]) + 1 if broken.size else 0
    return Decision(str(class_names[m]), m, float(p[-1]), step)


# ----------------------------------------------------------------------------- over episodes


def mean_sem(x: ArrayLike) -> tuple[Array, Array]:
    """Mean and standard error of the mean over the first axis (episodes).

    Parameters
    ----------
    x : array-like, shape (N, ...)
        ``N >= 1`` values per entry.

    Returns
    -------
    mean, sem : ndarray, shape (...)
        ``sem = std(ddof=1) / sqrt(N)``; zeros for ``N = 1``.
    """
    a = np.asarray(x, dtype=float)
    if a.shape[0] < 1:
        raise ValueError("mean_sem: needs at least one value")
    mean = a.mean(axis=0)
    if a.shape[0] == 1:
        return mean, np.zeros_like(mean)
    return mean, a.std(axis=0, ddof=1) / math.sqrt(a.shape[0])


def median_steps_to_decision(steps: list[int | None]) -> float | None:
    """Median steps to a decision, episodes without one counted as never (see module docstring).

    Parameters
    ----------
    steps : list of int or None
        :func:`decision_step` of each episode.

    Returns
    -------
    float or None
        ``None`` when more than half of the episodes never decide (or there are none).
    """
    n = len(steps)
    never = sum(s is None for s in steps)
    if n == 0 or never > n / 2:
        return None
    ordered = sorted(float(s) for s in steps if s is not None) + [math.inf] * never
    if n % 2 == 1:
        return ordered[n // 2]
    lo, hi = ordered[n // 2 - 1], ordered[n // 2]
    return lo if math.isinf(hi) else 0.5 * (lo + hi)


def calibration_table(p_map: ArrayLike, correct: ArrayLike, bins: int = CALIBRATION_BINS) -> list[dict[str, Any]]:
    """Reliability table: predicted MAP probability in bins against the observed frequency right.

    Parameters
    ----------
    p_map : array-like, shape (P,)
        MAP probability of each belief, in [0, 1].
    correct : array-like of bool, shape (P,)
        Whether that belief's MAP class is the true class.
    bins : int
        Equal-width bins on [0, 1]; a value of exactly 1 falls into the last bin.

    Returns
    -------
    list of dict
        One entry per non-empty bin, in order: ``{"p_low", "p_high", "count", "predicted",
        "observed"}`` (``predicted``: mean ``p_map`` in the bin; ``observed``: share correct).
    """
    p = np.clip(np.asarray(p_map, dtype=float).ravel(), 0.0, 1.0)
    c = np.asarray(correct, dtype=bool).ravel()
    if p.shape != c.shape:
        raise ValueError(f"calibration_table: {p.size} probabilities but {c.size} outcomes")
    idx = np.minimum((p * bins).astype(int), bins - 1)
    out = []
    for b in range(bins):
        sel = idx == b
        count = int(sel.sum())
        if count == 0:
            continue
        out.append(
            {
                "p_low": round(b / bins, 12),
                "p_high": round((b + 1) / bins, 12),
                "count": count,
                "predicted": float(p[sel].mean()),
                "observed": float(c[sel].mean()),
            }
        )
    return out


def arm_metrics(
    weights: ArrayLike,
    true_index: ArrayLike,
    entropy_nats: ArrayLike,
    attitude_deg: ArrayLike,
    position: ArrayLike,
    plan_s: ArrayLike,
    observed: ArrayLike,
    threshold: float = DECISION_THRESHOLD,
) -> dict[str, Any]:
    """The metrics of one arm over its ``N`` episodes (the fields of an ``fgmc-summary/1`` arm).

    Parameters
    ----------
    weights : array-like, shape (N, K + 1, M)
        Class probabilities per episode and step.
    true_index : array-like of int, shape (N,)
        True class of each episode.
    entropy_nats : array-like, shape (N, K + 1)
        Entropy per episode and step (nats).
    attitude_deg, position : array-like, shape (N, K + 1)
        Pose errors (deg; normalised).
    plan_s : array-like, shape (N, K)
        Planning time of each action (s).
    observed : array-like of bool, shape (N, K)
        Whether the observation after each action was taken.
    threshold : float
        Decision threshold on the MAP probability.

    Returns
    -------
    dict
        ``episodes``, ``steps`` (``[{k, class_error, entropy, attitude_error_deg, position_error}]``,
        each ``{mean, sem}``), ``plan_time_s_median``, ``no_observation_share``,
        ``decoding_accuracy``, ``steps_to_decision_median``, ``wrong_decision_share``,
        ``calibration``, plus ``decided_share`` and ``plan_time_s_mean``.
    """
    W = np.asarray(weights, dtype=float)
    m = np.asarray(true_index, dtype=int)
    N, K1, _ = W.shape
    series = {
        "class_error": 1.0 - W[np.arange(N), :, m],
        "entropy": np.asarray(entropy_nats, dtype=float),
        "attitude_error_deg": np.asarray(attitude_deg, dtype=float),
        "position_error": np.asarray(position, dtype=float),
    }
    stats = {name: mean_sem(x) for name, x in series.items()}
    steps = [
        {"k": k, **{name: {"mean": float(mu[k]), "sem": float(se[k])} for name, (mu, se) in stats.items()}}
        for k in range(K1)
    ]
    map_idx = W.argmax(axis=2)  # (N, K + 1)
    correct = map_idx == m[:, None]
    decisions = [decision_step(W[i], threshold) for i in range(N)]
    decided = [i for i, d in enumerate(decisions) if d is not None]
    wrong = [not correct[i, decisions[i]] for i in decided]
    plan = np.asarray(plan_s, dtype=float)
    obs = np.asarray(observed, dtype=bool)
    return {
        "episodes": int(N),
        "steps": steps,
        "plan_time_s_median": float(np.median(plan)) if plan.size else 0.0,
        "plan_time_s_mean": float(np.mean(plan)) if plan.size else 0.0,
        "no_observation_share": float(1.0 - obs.mean()) if obs.size else 0.0,
        "decoding_accuracy": float(correct[:, -1].mean()),
        "steps_to_decision_median": median_steps_to_decision(decisions),
        "decided_share": len(decided) / N,
        "wrong_decision_share": float(np.mean(wrong)) if wrong else None,
        "calibration": calibration_table(W.max(axis=2), correct),
    }
