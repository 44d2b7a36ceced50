"""The verdict on a decoded episode: decoded (which class, how sure, since when) or undecided, and why.

Every command that decodes (``fgmc replay``, ``fgmc run``, ``fgmc demo``) and the Python API
(:attr:`~fg_motioncomm.running.replay.ReplayResult.verdict`,
:attr:`~fg_motioncomm.running.closed_loop.ClosedLoopResult.verdict`) say the same thing in the
same words (:meth:`Verdict.describe`):

- **decoded** when the final belief's most probable class has a probability above the decision
  threshold (:data:`~fg_motioncomm.metrics.DECISION_THRESHOLD`, 0.95, the predicate of
  :func:`~fg_motioncomm.metrics.decision_step`); the decision comes from the posterior alone.
  When the log knows the class that was sent, the verdict adds whether the decision was right.
- **undecided** otherwise, with the reason when it is plain, in this order: no observation in any
  step (or, with the truth, the sender was never in the camera's view), an estimator graph that
  was restarted after a numerical failure, or an estimate that diverged (the most probable
  hypothesis' receiver position uncertain by more than the robots' initial distance).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.episode import EpisodeLog
from fg_motioncomm.metrics import DECISION_THRESHOLD, Decision, final_decision, probability_text, threshold_text
from fg_motioncomm.models import observe


def check_threshold(threshold: float) -> float:
    """``threshold`` as a float if it is a probability strictly between 0 and 1, else an ``InputError``."""
    try:
        value = float(threshold)
    except (TypeError, ValueError):
        raise InputError(f"threshold: expected a probability between 0 and 1, got {threshold!r}") from None
    if not 0.0 < value < 1.0:
        raise InputError(f"threshold: expected a probability between 0 and 1 (exclusive), got {threshold!r}")
    return value


@dataclass(frozen=True)
class Verdict:
    """Decoded or undecided, from the final belief.

    Attributes
    ----------
    decision : Decision or None
        The decided class, its probability and the step from which it held; ``None``: undecided.
    map_class : str
        The final belief's most probable class (decided or not).
    probability : float
        Its final probability.
    threshold : float
        The decision threshold used.
    reason : str or None
        Why the episode is undecided, when it is plain (``None`` when decided or not plain).
    true_class : str or None
        The class the log says was sent, if it says.
    true_probability : float or None
        The final probability of ``true_class``.
    """

    decision: Decision | None
    map_class: str
    probability: float
    threshold: float
    reason: str | None = None
    true_class: str | None = None
    true_probability: float | None = None

    @property
    def decided(self) -> bool:
        """Whether the episode decoded a class."""
        return self.decision is not None

    @property
    def correct(self) -> bool | None:
        """Whether the decision is the true class; ``None`` when undecided or without truth."""
        if self.decision is None or self.true_class is None:
            return None
        return self.decision.class_name == self.true_class

    def describe(self) -> str:
        """One line: ``decoded narrow: P = 0.991 > 0.95 since step 12; right (sent: narrow)``.

        Undecided: ``undecided: most probable wide, P = 0.335, not above 0.95 (no observation in
        any step)``.
        """
        d = self.decision
        if d is not None:
            p, t = probability_text(d.probability, self.threshold), threshold_text(self.threshold)
            text = f"decoded {d.class_name}: P = {p} > {t} since step {d.step}"
            if self.true_class is not None:
                text += f"; {'right' if self.correct else 'WRONG'} (sent: {self.true_class})"
            return text
        p, t = probability_text(self.probability, self.threshold), threshold_text(self.threshold)
        text = f"undecided: most probable {self.map_class}, P = {p}, not above {t}"
        if self.true_class is not None and self.true_probability is not None:
            text += f"; sent: {self.true_class}, P = {probability_text(self.true_probability)}"
        if self.reason:
            text += f" ({self.reason})"
        return text


def sender_in_view(log: EpisodeLog) -> np.ndarray | None:
    """Per step ``k = 1 .. K``, whether the true sender was inside the camera image; ``None`` without truth."""
    if log.truth_states is None or log.K == 0:
        return None
    z, depth = observe(np.asarray(log.truth_states)[1:], log.camera)
    return np.asarray(log.camera.inside(z, depth), dtype=bool)


def undecided_reason(
    log: EpisodeLog,
    prior: GaussianMixtureBelief,
    final: GaussianMixtureBelief,
    restarts: Sequence[tuple[int, int, str]] = (),
) -> str | None:
    """The plain reason an episode ended undecided, or ``None`` (see the module docstring for the order).

    Parameters
    ----------
    log : EpisodeLog
        The episode (its observations and, if recorded, its truth).
    prior, final : GaussianMixtureBelief
        The beliefs after 0 and after ``K`` steps.
    restarts : sequence of (step, hypothesis, message)
        Graphs the estimator restarted (:attr:`~fg_motioncomm.estimators.isam2.ISAM2Estimator.restarts`).
    """
    names = log.codebook.class_names
    K = log.K
    if K > 0 and all(z is None for z in log.observations):
        in_view = sender_in_view(log)
        if in_view is not None and not in_view.any():
            return f"the sender was never in the camera's view in {K} steps"
        return f"no observation in any of the {K} steps"
    if restarts:
        k, m, _ = restarts[0]
        more = f" and {len(restarts) - 1} more time(s)" if len(restarts) > 1 else ""
        cls = names[int(final.classes[m])]  # restarts name the component; say its class
        return f"the estimator restarted the graph of {cls!r} at step {k + 1}{more} after a numerical failure"
    m = final.map_component
    cov = final.cov[m, 3:6, 3:6]
    # the initial distance from the prior's heaviest component of the same class (the components
    # of the final belief need not be the prior's when the mixture is managed)
    same = prior.components_of(int(final.classes[m]))
    j = int(same[np.argmax(prior.log_weights[same])])
    d0 = float(np.linalg.norm(prior.mean[j, 6:9] - prior.mean[j, 3:6]))
    if not np.all(np.isfinite(cov)) or not np.all(np.isfinite(final.mean[m])):
        return "the estimate diverged (not a finite number)"
    spread = float(np.sqrt(max(np.linalg.eigvalsh(0.5 * (cov + cov.T))[-1], 0.0)))
    if spread > d0:
        return (
            f"the estimate diverged: the receiver position is uncertain by {spread:.1f} m (1 sigma), "
            f"more than the robots' initial distance {d0:.1f} m"
        )
    return None


def episode_verdict(
    log: EpisodeLog,
    weights: ArrayLike,
    prior: GaussianMixtureBelief,
    final: GaussianMixtureBelief,
    restarts: Sequence[tuple[int, int, str]] = (),
    threshold: float = DECISION_THRESHOLD,
) -> Verdict:
    """The verdict on an episode decoded with the class probabilities ``weights``.

    Parameters
    ----------
    log : EpisodeLog
    weights : array-like, shape (K + 1, M)
        Class probabilities after 0, 1, ..., K steps.
    prior, final : GaussianMixtureBelief
        The beliefs after 0 and after ``K`` steps (for the reason of an undecided episode).
    restarts : sequence of (step, hypothesis, message)
        Restarted estimator graphs.
    threshold : float
        Decision threshold in ``(0, 1)``.

    Raises
    ------
    InputError
        ``threshold`` is not strictly between 0 and 1.
    """
    threshold = check_threshold(threshold)
    W = np.asarray(weights, dtype=float)
    names = log.codebook.class_names
    decision = final_decision(W, names, threshold)
    m = int(np.argmax(W[-1]))
    true_p = None
    if log.truth_class is not None:
        true_p = float(W[-1, log.codebook.index(log.truth_class)])
    reason = None if decision is not None else undecided_reason(log, prior, final, restarts)
    return Verdict(decision, names[m], float(W[-1, m]), threshold, reason, log.truth_class, true_p)
