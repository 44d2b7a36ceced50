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
accuracy, the steps to a decision and how often it was wrong, and a calibration table; and the
scores of the class probabilities as forecasts (per-step log loss and Brier score, the expected
calibration error, wrong-decision shares at several thresholds).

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
  the true one;
- log loss: ``-ln P(m_true)`` per step (nats), with ``P(m_true)`` clipped to
  ``[LOG_LOSS_FLOOR, 1]`` so that a zero probability gives a finite, large loss
  (``-ln 1e-12 = 27.6``); a uniform belief over ``M`` classes scores ``ln M`` (1.10 for 3);
- Brier score: ``sum_m (P(m) - [m = m_true])^2`` per step, the multi-class form summed over
  classes (not divided by ``M``): 0 for certainty in the true class, 2 for certainty in a wrong
  one, ``1 - 1/M`` for a uniform belief;
- expected calibration error (ECE): over the bins of the calibration table,
  ``sum_b (count_b / total) |predicted_b - observed_b|``, so that it is read off the same
  reliability table (all beliefs ``k = 0 .. K``);
- the decisions above at each of :data:`DECISION_THRESHOLDS`: the share of episodes that decide
  and the wrong-decision share among those.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array, rotation_angle_between

#: A decision is taken when the MAP class's probability first exceeds this.
DECISION_THRESHOLD = 0.95
#: Number of equal-width bins of the calibration table on [0, 1].
CALIBRATION_BINS = 10
#: Decision thresholds of the wrong-decision shares in a summary (keys ``"0.9"``, ``"0.95"``, ``"0.99"``).
DECISION_THRESHOLDS = (0.9, 0.95, 0.99)
#: Smallest probability of the true class that the log loss uses (a loss of at most 27.6 nats).
LOG_LOSS_FLOOR = 1e-12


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


def log_loss(weights: ArrayLike, true_index: int, floor: float = LOG_LOSS_FLOOR) -> Array:
    """Log loss ``-ln P(m_true)`` per step (nats), the probability clipped to ``[floor, 1]``.

    The floor keeps a zero probability of the true class finite (``-ln 1e-12 = 27.6`` nats);
    the clip at 1 only removes round-off, so the loss is never negative. A uniform belief over
    ``M`` classes scores ``ln M``.

    Parameters
    ----------
    weights, true_index
        As for :func:`class_error`: ``(K + 1, M)`` class probabilities, the true class's index.
    floor : float
        Smallest probability used (default :data:`LOG_LOSS_FLOOR`).

    Returns
    -------
    ndarray, shape (K + 1,)
        In ``[0, -ln floor]``.
    """
    w = np.asarray(weights, dtype=float)
    return -np.log(np.clip(w[:, int(true_index)], floor, 1.0))


def brier_score(weights: ArrayLike, true_index: int) -> Array:
    """Multi-class Brier score ``sum_m (P(m) - [m = m_true])^2`` per step.

    Summed over the classes, not divided by ``M``: 0 for certainty in the true class, 2 for
    certainty in a wrong one, ``1 - 1/M`` for a uniform belief. ``weights`` (``(K + 1, M)``) and
    ``true_index`` are as for :func:`class_error`.

    Returns
    -------
    ndarray, shape (K + 1,)
        In ``[0, 2]`` (up to round-off).
    """
    w = np.asarray(weights, dtype=float)
    onehot = np.zeros(w.shape[1])
    onehot[int(true_index)] = 1.0
    return np.sum((w - onehot) ** 2, axis=1)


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


def above_threshold(p: ArrayLike | float, threshold: float) -> np.ndarray | bool:
    """The decision rule, in one place: a class is decided while its probability is strictly above ``threshold``.

    Parameters
    ----------
    p : float or array-like
        Class (or block) probabilities.
    threshold : float
        The decision threshold, in (0, 1).

    Returns
    -------
    bool or ndarray of bool
        ``p > threshold``, elementwise.
    """
    out = np.asarray(p, dtype=float) > threshold
    return bool(out) if out.ndim == 0 else out


def threshold_text(threshold: float) -> str:
    """A threshold as printed: the shortest text that reads back to it (``0.95``, ``0.9999999``)."""
    return repr(float(threshold))


def probability_text(p: float, threshold: float | None = None, decimals: int = 3) -> str:
    """A probability as printed: ``decimals`` places, or as many more as it takes to stay true.

    The text never reads 1 (or 0) for a probability that is not exactly 1 (or 0), and, with a
    ``threshold``, sits on the same side of it as ``p`` (``0.9999999`` decided above a threshold
    of 0.9999999 does not print as ``1.000 > 0.9999999``, nor 0.9499 as ``0.950, not above 0.95``).

    Parameters
    ----------
    p : float
        In [0, 1].
    threshold : float, optional
    decimals : int
        The fewest decimal places.
    """
    p = float(p)
    for places in range(decimals, 18):
        text = f"{p:.{places}f}"
        v = float(text)
        true = (v != 1.0 or p == 1.0) and (v != 0.0 or p == 0.0)
        if threshold is not None:
            true = true and (v > threshold) == (p > threshold)
        if true:
            return text
    return repr(p)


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
    hits = np.flatnonzero(above_threshold(p, threshold))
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
    held = above_threshold(p, threshold) & (w.argmax(axis=1) == m)
    if not held[-1]:
        return None
    broken = np.flatnonzero(~held)
    step = int(broken[-1]) + 1 if broken.size else 0
    return Decision(str(class_names[m]), m, float(p[-1]), step)


# ----------------------------------------------------------------------------- over episodes


class DecisionShares(NamedTuple):
    """How the episodes of an arm decide at one threshold."""

    #: Share of the episodes with a decision (:func:`decision_step` not ``None``).
    decided: float
    #: Among those, the share whose MAP class at the decision step is not the true class;
    #: ``None`` when no episode decided.
    wrong: float | None


def threshold_key(threshold: float) -> str:
    """The summary's key of a decision threshold: ``0.95 -> "0.95"``."""
    return f"{threshold:g}"


def decision_shares(weights: ArrayLike, true_index: ArrayLike, threshold: float = DECISION_THRESHOLD) -> DecisionShares:
    """Decided and wrong-decision shares of an arm at one threshold (module docstring).

    Parameters
    ----------
    weights, true_index
        As for :func:`arm_metrics`: ``(N, K + 1, M)`` class probabilities, ``(N,)`` true classes.
    threshold : float
        A decision is the first step whose MAP probability is strictly above it.

    Returns
    -------
    DecisionShares
        ``decided`` in [0, 1]; ``wrong`` in [0, 1] or ``None``.
    """
    W = np.asarray(weights, dtype=float)
    m = np.asarray(true_index, dtype=int)
    decisions = [decision_step(W[i], threshold) for i in range(W.shape[0])]
    decided = [i for i, d in enumerate(decisions) if d is not None]
    wrong = [int(W[i, decisions[i]].argmax()) != m[i] for i in decided]
    return DecisionShares(len(decided) / W.shape[0], float(np.mean(wrong)) if wrong else None)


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


def calibration_error_from_table(table: list[dict[str, Any]]) -> float:
    """Expected calibration error read off a reliability table.

    Parameters
    ----------
    table : list of dict
        Bins as :func:`calibration_table` gives them (``count``, ``predicted``, ``observed``);
        empty bins are left out.

    Returns
    -------
    float
        ``sum_b (count_b / total) |predicted_b - observed_b|``, in [0, 1].

    Raises
    ------
    ValueError
        No belief in the table.
    """
    full = [b for b in table if b["count"] > 0]
    total = sum(b["count"] for b in full)
    if total == 0:
        raise ValueError("calibration_error_from_table: no beliefs")
    return float(sum(b["count"] / total * abs(b["predicted"] - b["observed"]) for b in full))


def expected_calibration_error(p_map: ArrayLike, correct: ArrayLike, bins: int = CALIBRATION_BINS) -> float:
    """Expected calibration error of the MAP probability, in the bins of :func:`calibration_table`.

    ``p_map`` ``(P,)``, ``correct`` ``(P,)`` and ``bins`` are those of :func:`calibration_table`
    (the reliability table this error is read from).

    Returns
    -------
    float
        ``sum_b (count_b / P) |mean p_map in b - share correct in b|``, in [0, 1]: 0 when every
        bin's mean predicted probability equals its observed frequency.
    """
    return calibration_error_from_table(calibration_table(p_map, correct, bins))


def arm_metrics(
    weights: ArrayLike,
    true_index: ArrayLike,
    entropy_nats: ArrayLike,
    attitude_deg: ArrayLike,
    position: ArrayLike,
    plan_s: ArrayLike,
    observed: ArrayLike,
    threshold: float = DECISION_THRESHOLD,
    thresholds: tuple[float, ...] = DECISION_THRESHOLDS,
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
        Planning time of each action (s). ``plan_time_s_median`` and ``_mean`` are taken over the
        actions with a positive time, those a planner chose: a held step (the planner's ``hold``, or
        ``hold_action`` once a symbol is decided) and ``stay``'s zero control record 0 s and are
        left out (0 when no action was planned).
    observed : array-like of bool, shape (N, K)
        Whether the observation after each action was taken.
    threshold : float
        Decision threshold on the MAP probability.
    thresholds : tuple of float
        Thresholds of ``decided_shares`` and ``wrong_decision_shares``.

    Returns
    -------
    dict
        ``episodes``, ``steps`` (``[{k, class_error, entropy, attitude_error_deg, position_error,
        log_loss, brier}]``, each ``{mean, sem}``), ``plan_time_s_median``,
        ``no_observation_share``, ``decoding_accuracy``, ``steps_to_decision_median``,
        ``wrong_decision_share``, ``calibration``, plus ``decided_share``, ``plan_time_s_mean``,
        ``ece`` (:func:`calibration_error_from_table` of ``calibration``), ``log_loss_final``
        (``{mean, sem}`` at ``k = K``), and ``decided_shares`` / ``wrong_decision_shares``
        (``{threshold_key(t): share}`` for ``t`` in ``thresholds``; a wrong share is ``None``
        when no episode decided).
    """
    W = np.asarray(weights, dtype=float)
    m = np.asarray(true_index, dtype=int)
    N, K1, _ = W.shape
    series = {
        "class_error": 1.0 - W[np.arange(N), :, m],
        "entropy": np.asarray(entropy_nats, dtype=float),
        "attitude_error_deg": np.asarray(attitude_deg, dtype=float),
        "position_error": np.asarray(position, dtype=float),
        "log_loss": np.array([log_loss(W[i], m[i]) for i in range(N)]).reshape(N, K1),
        "brier": np.array([brier_score(W[i], m[i]) for i in range(N)]).reshape(N, K1),
    }
    stats = {name: mean_sem(x) for name, x in series.items()}
    steps = [
        {"k": k, **{name: {"mean": float(mu[k]), "sem": float(se[k])} for name, (mu, se) in stats.items()}}
        for k in range(K1)
    ]
    map_idx = W.argmax(axis=2)  # (N, K + 1)
    correct = map_idx == m[:, None]
    decisions = [decision_step(W[i], threshold) for i in range(N)]
    at = {threshold_key(t): decision_shares(W, m, t) for t in thresholds}
    main = decision_shares(W, m, threshold)
    plan = np.asarray(plan_s, dtype=float)
    plan = plan[plan > 0.0]  # the actions a planner chose: a held step asks none and records 0 s
    obs = np.asarray(observed, dtype=bool)
    calibration = calibration_table(W.max(axis=2), correct)
    return {
        "episodes": int(N),
        "steps": steps,
        "plan_time_s_median": float(np.median(plan)) if plan.size else 0.0,
        "plan_time_s_mean": float(np.mean(plan)) if plan.size else 0.0,
        "no_observation_share": float(1.0 - obs.mean()) if obs.size else 0.0,
        "decoding_accuracy": float(correct[:, -1].mean()),
        "steps_to_decision_median": median_steps_to_decision(decisions),
        "decided_share": main.decided,
        "wrong_decision_share": main.wrong,
        "calibration": calibration,
        "ece": calibration_error_from_table(calibration),
        "log_loss_final": dict(steps[-1]["log_loss"]),
        "decided_shares": {key: d.decided for key, d in at.items()},
        "wrong_decision_shares": {key: d.wrong for key, d in at.items()},
    }


def channel_metrics(
    sent: ArrayLike,
    decided: ArrayLike,
    decision_steps: ArrayLike,
    sender_steps: int,
    n_classes: int,
    step_seconds: float = 7.0,
) -> dict[str, Any]:
    """The motion channel's figures over the symbols of ``N`` message episodes (``docs/messages.md``).

    Parameters
    ----------
    sent : array-like of int, shape (N, L)
        Class sent per episode and symbol position.
    decided : array-like of int, shape (N, L)
        Class decided, ``-1`` for an erasure.
    decision_steps : array-like, shape (N, L)
        Steps of the symbol to its decision (``0 .. S``), ``nan`` for an erasure.
    sender_steps : int
        Steps flown after the initialisations, all episodes and symbols (``N L S``).
    n_classes : int
        ``C``: ``log2 C`` bits per correct symbol.
    step_seconds : float
        Duration of a step (s), 7 in the paper's scenario.

    Returns
    -------
    dict
        ``symbols``, ``symbols_correct``, ``symbol_error_rate`` (wrong decisions / symbols),
        ``erasure_rate`` (erasures / symbols), ``sender_steps``, ``bits_per_minute``
        (``symbols_correct log2(C) / (sender_steps step_seconds / 60)``), and ``by_position``: per
        position ``i`` ``{position, symbols, correct, erasures, wrong, steps_median,
        steps_median_decided}``, where ``steps_median`` counts an erasure as never (``None`` when
        more than half are erased) and ``steps_median_decided`` is over the decided symbols
        (``None`` when none).
    """
    s = np.asarray(sent, dtype=int)
    d = np.asarray(decided, dtype=int)
    st = np.asarray(decision_steps, dtype=float)
    if s.shape != d.shape or s.shape != st.shape or s.ndim != 2:
        raise ValueError(
            f"sent, decided, decision_steps: expected one (N, L) shape, got {s.shape}, {d.shape}, {st.shape}"
        )
    total = int(s.size)
    correct = int(np.sum(d == s))
    erased = int(np.sum(d < 0))
    wrong = total - correct - erased
    minutes = sender_steps * step_seconds / 60.0
    by_position = []
    for i in range(s.shape[1]):
        col = st[:, i]
        inf = np.where(np.isnan(col), np.inf, col)
        med = float(np.median(inf)) if col.size else float("inf")
        dec = col[~np.isnan(col)]
        by_position.append(
            {
                "position": i,
                "symbols": int(col.size),
                "correct": int(np.sum(d[:, i] == s[:, i])),
                "erasures": int(np.sum(d[:, i] < 0)),
                "wrong": int(np.sum((d[:, i] >= 0) & (d[:, i] != s[:, i]))),
                "steps_median": None if not np.isfinite(med) else med,
                "steps_median_decided": float(np.median(dec)) if dec.size else None,
            }
        )
    return {
        "symbols": total,
        "symbols_correct": correct,
        "symbol_error_rate": wrong / total if total else 0.0,
        "erasure_rate": erased / total if total else 0.0,
        "sender_steps": int(sender_steps),
        "bits_per_minute": correct * float(np.log2(n_classes)) / minutes if minutes > 0 else 0.0,
        "by_position": by_position,
    }
