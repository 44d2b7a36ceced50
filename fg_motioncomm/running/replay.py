"""Replay a recorded episode log through an estimator: the ``fgmc replay`` API.

The belief starts from the log's ``prior`` when it has one, otherwise from the initialisation
of Sec. IV on ``init_observations``; then every ``(u, z)`` step of the log is filtered by a
:class:`~fg_motioncomm.running.receiver.Receiver` (the online API, without a policy), so that a
replay decodes exactly as a robot running the receiver would.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators import DEFAULT_ESTIMATOR, ESTIMATORS
from fg_motioncomm.estimators.base import EKFEstimator, Estimator
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.estimators.init import initialise_belief
from fg_motioncomm.formats.codebook import Codebook
from fg_motioncomm.formats.episode import EpisodeLog, load_episode
from fg_motioncomm.geometry import Array
from fg_motioncomm.metrics import DECISION_THRESHOLD, Decision
from fg_motioncomm.models.camera import Camera
from fg_motioncomm.running.verdict import Verdict, check_threshold, episode_verdict
from fg_motioncomm.scenario import DEFAULT_INIT_MODES, DEFAULT_INIT_SPLIT

if TYPE_CHECKING:
    from fg_motioncomm.estimators.isam2 import ISAM2Settings

__all__ = ["DEFAULT_ESTIMATOR", "ESTIMATORS", "ReplayResult", "check_estimator", "make_estimator", "replay"]


def check_estimator(name: str) -> str:
    """``name`` if it is one of :data:`ESTIMATORS`; else an ``InputError`` (``estimator: unknown ...``)."""
    if name not in ESTIMATORS:
        raise InputError(f"estimator: unknown estimator {name!r} (choose from {', '.join(ESTIMATORS)})")
    return name


def make_estimator(
    name: str, log: EpisodeLog, prior: GaussianMixtureBelief, isam2_settings: ISAM2Settings | None = None
) -> Estimator:
    """Build the named estimator for a log's codebook, camera and noise, started at ``prior``.

    ``isam2_settings`` (lag, chart, relinearisation) applies to ``"isam2"``; default
    ``ISAM2Settings()``.
    """
    return build_estimator(name, log.codebook, log.camera, log.Q, log.R, prior, isam2_settings)


def build_estimator(
    name: str,
    codebook: Codebook,
    camera: Camera,
    Q: Array,
    R: Array,
    prior: GaussianMixtureBelief,
    isam2_settings: ISAM2Settings | None = None,
) -> Estimator:
    """:func:`make_estimator` from its parts: codebook, camera, ``Q`` (9, 9) and ``R`` (2, 2), prior."""
    if check_estimator(name) == "ekf":
        ekf = MultiHypothesisEKF(np.asarray(codebook.waypoints), camera=camera, Q=Q, R=R)
        return EKFEstimator(ekf, prior)
    from fg_motioncomm.estimators.isam2 import ISAM2Estimator

    return ISAM2Estimator(np.asarray(codebook.waypoints), prior, camera=camera, Q=Q, R=R, settings=isam2_settings)


@dataclass(frozen=True)
class ReplayResult:
    """What an estimator made of a log.

    Attributes
    ----------
    estimator : str
    class_names : tuple of str
    beliefs : list of GaussianMixtureBelief
        Beliefs after 0 (the prior), 1, ..., K steps; empty when the replay was run with
        ``keep_beliefs=False`` (a long run streamed through ``on_step``).
    step_seconds : ndarray, shape (K,)
        Wall-clock time of each step (s).
    log_weights : ndarray, shape (K + 1, M)
        Log class probabilities after each step (always kept).
    map_means : ndarray, shape (K + 1, 9)
        Mean of the most probable hypothesis after each step (always kept).
    prior, final : GaussianMixtureBelief
        The beliefs after 0 and K steps.
    verdict : Verdict
        Decoded or undecided, from the final belief (:mod:`~fg_motioncomm.running.verdict`).
    restarts : tuple of (step, hypothesis, message)
        Graphs the estimator restarted after a numerical failure (iSAM2 only).
    symbols : tuple of SymbolDecoding, or None
        A message log's (one with ``schedule``) per-symbol decisions
        (:mod:`~fg_motioncomm.running.message`); ``None`` for a single-class log. The verdict is
        then the last symbol's.
    """

    estimator: str
    class_names: tuple[str, ...]
    beliefs: list[GaussianMixtureBelief]
    step_seconds: np.ndarray
    log_weights: np.ndarray
    map_means: np.ndarray
    prior: GaussianMixtureBelief
    final: GaussianMixtureBelief
    verdict: Verdict
    restarts: tuple[tuple[int, int, str], ...] = ()
    symbols: tuple | None = None

    @property
    def weights(self) -> np.ndarray:
        """Class probabilities after each step, shape (K + 1, M)."""
        return np.exp(self.log_weights)

    @property
    def decision(self) -> Decision | None:
        """The decoded class, its probability and the step since which it held; ``None``: undecided."""
        return self.verdict.decision

    def to_trace(self) -> dict:
        """The ``fgmc-trace/1`` object of this replay (needs the beliefs: ``keep_beliefs=True``)."""
        from fg_motioncomm.formats.trace import trace_to_dict

        if len(self.beliefs) != len(self.log_weights):
            raise ValueError("to_trace: the beliefs were not kept (keep_beliefs=False); stream them with on_step")
        return trace_to_dict(self.estimator, self.class_names, self.beliefs)


def initial_belief(
    log: EpisodeLog,
    init_modes: int = DEFAULT_INIT_MODES,
    init_split: int = DEFAULT_INIT_SPLIT,
    init_tilt_std: float | None = None,
) -> GaussianMixtureBelief:
    """The log's prior, or the Sec. IV initialisation from its ``init_observations``.

    ``init_modes`` is the most components per class of the initialisation
    (:func:`~fg_motioncomm.estimators.init.initialise_belief`'s ``modes``; 1 = the paper's
    prior; a log's own prior is used as it is). ``init_tilt_std`` (rad) conditions every
    component on a level receiver, roll and pitch known to that standard deviation
    (:func:`~fg_motioncomm.estimators.tilt.condition_on_tilt`; ``None`` = not at all), before
    ``init_split`` splits every component that many times along its most informative direction
    (:func:`~fg_motioncomm.estimators.mixture.split_informative`; 0 = no split).
    """
    if log.prior is not None:
        prior = log.prior
    elif log.init_observations is None:
        raise InputError("prior: the log has neither a prior nor init_observations")
    else:
        prior = initialise_belief(
            np.asarray(log.codebook.waypoints), log.init_observations, log.camera, log.R, log.Q,
            class_names=log.codebook.class_names, modes=init_modes, hold_cov=log.Q_hold,
        )  # fmt: skip
    if init_tilt_std is not None:
        from fg_motioncomm.estimators.tilt import condition_on_tilt

        prior = condition_on_tilt(prior, init_tilt_std)
    if init_split:
        from fg_motioncomm.estimators.mixture import split_informative

        prior = split_informative(prior, np.asarray(log.codebook.waypoints), log.camera, log.R, init_split)
    return prior


def replay(
    log: EpisodeLog | str | os.PathLike[str],
    estimator: str = DEFAULT_ESTIMATOR,
    isam2_settings: ISAM2Settings | None = None,
    *,
    threshold: float = DECISION_THRESHOLD,
    on_step: Callable[[GaussianMixtureBelief], None] | None = None,
    keep_beliefs: bool = True,
) -> ReplayResult:
    """Run an estimator over a recorded log.

    Parameters
    ----------
    log : EpisodeLog or path
        A validated log, or the path of a ``fgmc-episode/1`` file (then a refusal names it).
    estimator : {"isam2", "ekf"}
        Which estimator to run (default :data:`DEFAULT_ESTIMATOR`).
    isam2_settings : ISAM2Settings, optional
        Lag, chart and relinearisation of the ``"isam2"`` estimator (default ``ISAM2Settings()``).
    threshold : float
        Decision threshold of the verdict, in ``(0, 1)`` (default 0.95).
    on_step : callable, optional
        Called with every belief as soon as it is known, ``k = 0`` (the prior) to ``K``: to
        stream a trace (:class:`~fg_motioncomm.formats.trace.TraceWriter`) or show progress.
    keep_beliefs : bool
        Keep every belief in :attr:`ReplayResult.beliefs`; ``False`` keeps only the per-step
        weights and MAP means, so that memory stays flat on a long log.

    Returns
    -------
    ReplayResult

    Raises
    ------
    InputError
        An unknown estimator, a bad threshold, or a log the estimator cannot start from.

    Examples
    --------
    >>> result = replay("episode.json")                     # doctest: +SKIP
    >>> result.verdict.describe()                           # doctest: +SKIP
    'decoded narrow: P = 0.991 > 0.95 since step 12; right (sent: narrow)'
    """
    source = None
    if not isinstance(log, EpisodeLog):
        source = os.fspath(log)
        log = load_episode(log)
    check_estimator(estimator)
    threshold = check_threshold(threshold)
    try:
        # a message log decodes from the paper's prior, as its receiver did (running.message)
        prior = initial_belief(log)
    except InputError as err:
        if source is None:
            raise
        raise InputError(f"{source}: {err}") from None
    if log.schedule is not None:
        return _replay_message(log, estimator, isam2_settings, prior, threshold, on_step, keep_beliefs)
    from fg_motioncomm.running.receiver import Receiver

    receiver = Receiver(
        log.codebook, log.camera, Q=log.Q, R=log.R, estimator=estimator, policy=None, isam2_settings=isam2_settings,
        threshold=threshold, prior=prior,
    )  # fmt: skip
    K, M = log.K, prior.n_classes
    log_w = np.empty((K + 1, M))
    map_means = np.empty((K + 1, 9))
    times = np.empty(K)
    beliefs = [prior] if keep_beliefs else []

    def record(k: int, b: GaussianMixtureBelief) -> None:
        log_w[k] = b.class_log_weights
        map_means[k] = b.mean[b.map_component]
        if on_step is not None:
            on_step(b)

    record(0, prior)
    b = prior
    for k, (u, z) in enumerate(zip(log.controls, log.observations, strict=True), start=1):
        b = receiver.step(u, z)
        times[k - 1] = receiver.last_step_seconds
        if keep_beliefs:
            beliefs.append(b)
        record(k, b)
    restarts = receiver.restarts
    verdict = episode_verdict(log, np.exp(log_w), prior, b, restarts, threshold)
    names = tuple(log.codebook.class_names)
    return ReplayResult(estimator, names, beliefs, times, log_w, map_means, prior, b, verdict, restarts)


def _replay_message(
    log: EpisodeLog,
    estimator: str,
    isam2_settings: ISAM2Settings | None,
    prior: GaussianMixtureBelief,
    threshold: float,
    on_step: Callable[[GaussianMixtureBelief], None] | None,
    keep_beliefs: bool,
) -> ReplayResult:
    """:func:`replay` of a message log: symbol by symbol (:func:`~fg_motioncomm.running.message.replay_message`)."""
    import dataclasses

    from fg_motioncomm.running.message import replay_message

    symbols, beliefs, seconds, restarts = replay_message(
        log, estimator, isam2_settings, threshold=threshold, prior=prior, on_step=on_step
    )
    log_w = np.array([b.class_log_weights for b in beliefs])
    map_means = np.array([b.mean[b.map_component] for b in beliefs])
    names = tuple(log.codebook.class_names)
    last = log.truth_message[len(symbols) - 1] if log.truth_message is not None and symbols else log.truth_class
    first = symbols[-1].first_step if symbols else 0
    view = dataclasses.replace(
        log, controls=log.controls[first:], observations=log.observations[first:], truth_class=last,
        truth_states=None if log.truth_states is None else log.truth_states[first:], schedule=None,
        truth_message=None,
    )  # fmt: skip
    weights = np.exp(log_w[first:])
    verdict = episode_verdict(view, weights, beliefs[first], beliefs[-1], restarts, threshold)
    kept = beliefs if keep_beliefs else []
    return ReplayResult(
        estimator, names, kept, np.array(seconds), log_w, map_means, prior, beliefs[-1], verdict, restarts,
        tuple(symbols),
    )  # fmt: skip
