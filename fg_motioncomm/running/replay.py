"""Replay a recorded episode log through an estimator: the ``fgmc replay`` API.

The belief starts from the log's ``prior`` when it has one, otherwise from the initialisation
of Sec. IV on ``init_observations``; then every ``(u, z)`` step of the log is filtered by a
:class:`~fg_motioncomm.running.receiver.Receiver` (the online API, without a policy), so that a
replay decodes exactly as a robot running the receiver would.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators import DEFAULT_ESTIMATOR, ESTIMATORS, factory
from fg_motioncomm.estimators.base import Estimator
from fg_motioncomm.estimators.decoder import DEFAULT_DECODER, DecoderSpec, decoder_for, log_decoder
from fg_motioncomm.estimators.settings import StartSettings
from fg_motioncomm.formats.episode import EpisodeLog, load_episode
from fg_motioncomm.metrics import Decision
from fg_motioncomm.running.verdict import Verdict, episode_verdict
from fg_motioncomm.scenario import DEFAULT_INIT_MODES, DEFAULT_INIT_SPLIT

__all__ = [
    "DEFAULT_ESTIMATOR",
    "ESTIMATORS",
    "ReplayResult",
    "check_estimator",
    "log_decoder",
    "make_estimator",
    "replay",
]


def check_estimator(name: str) -> str:
    """``name`` if it is one of :data:`ESTIMATORS`; else an ``InputError`` (``estimator: unknown ...``)."""
    if name not in ESTIMATORS:
        raise InputError(f"estimator: unknown estimator {name!r} (choose from {', '.join(ESTIMATORS)})")
    return name


def make_estimator(
    name: str, log: EpisodeLog, prior: GaussianMixtureBelief, decoder: DecoderSpec | None = None
) -> Estimator:
    """The named estimator of ``decoder`` (default: the ``default`` preset) for a log's codebook, camera and noise."""
    spec = (DEFAULT_DECODER if decoder is None else decoder).with_estimator(check_estimator(name))
    return factory.make_estimator(spec, log.codebook, log.camera, log.Q, log.R, prior)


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
    decoder : DecoderSpec
        The spec that decoded (the estimator included).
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
    decoder: DecoderSpec = DEFAULT_DECODER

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
        return trace_to_dict(self.estimator, self.class_names, self.beliefs, decoder=self.decoder.to_dict())


def initial_belief(
    log: EpisodeLog,
    init_modes: int = DEFAULT_INIT_MODES,
    init_split: int = DEFAULT_INIT_SPLIT,
    init_tilt_std: float | None = None,
) -> GaussianMixtureBelief:
    """The log's prior, or the Sec. IV start of its ``init_observations`` with these start settings.

    :func:`~fg_motioncomm.estimators.factory.start_belief` with ``StartSettings(modes=init_modes,
    split=init_split)`` and ``init_tilt_std`` (rad) as the tilt; the noise's sigma of eq. 22.
    """
    tilt = None if init_tilt_std is None else math.degrees(init_tilt_std)
    return factory.start_belief(log, StartSettings(modes=int(init_modes), split=int(init_split), tilt_deg=tilt))


def replay(
    log: EpisodeLog | str | os.PathLike[str],
    estimator: str | None = None,
    *,
    decoder: DecoderSpec | str | None = None,
    on_step: Callable[[GaussianMixtureBelief], None] | None = None,
    keep_beliefs: bool = True,
) -> ReplayResult:
    """Run a decoder over a recorded log.

    Parameters
    ----------
    log : EpisodeLog or path
        A validated log, or the path of a ``fgmc-episode/1`` file (then a refusal names it).
    estimator : {"isam2", "ekf"}, optional
        Overrides the decoder's estimator (``None``: the decoder's).
    decoder : DecoderSpec or str, optional
        A spec, a preset name or a ``fgmc-decoder/1`` file. ``None`` (default): the spec the log
        records (its ``decoder``), else the ``default`` preset, so that a replay decodes as its
        run did. :attr:`ReplayResult.decoder` says which spec decoded.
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
        An unknown estimator or decoder, a log whose recorded decoder is malformed, or a log the
        estimator cannot start from.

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
    if estimator is not None:
        check_estimator(estimator)
    try:
        spec = decoder_for(log, decoder, estimator)
        prior = factory.start_belief(log, spec.start)
    except InputError as err:
        if source is None:
            raise
        raise InputError(f"{source}: {err}") from None
    if log.schedule is not None:
        return _replay_message(log, spec, prior, on_step, keep_beliefs)
    from fg_motioncomm.running.receiver import Receiver

    receiver = Receiver(log.codebook, log.camera, rng=0, Q=log.Q, R=log.R, decoder=spec, policy=None, prior=prior)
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
    verdict = episode_verdict(log, np.exp(log_w), prior, b, restarts, spec.threshold)
    names = tuple(log.codebook.class_names)
    return ReplayResult(spec.estimator, names, beliefs, times, log_w, map_means, prior, b, verdict, restarts,
                        decoder=spec)  # fmt: skip


def _replay_message(
    log: EpisodeLog,
    spec: DecoderSpec,
    prior: GaussianMixtureBelief,
    on_step: Callable[[GaussianMixtureBelief], None] | None,
    keep_beliefs: bool,
) -> ReplayResult:
    """:func:`replay` of a message log: symbol by symbol (:func:`~fg_motioncomm.running.message.replay_message`)."""
    from fg_motioncomm.running.message import last_symbol_verdict, replay_message

    symbols, beliefs, seconds, restarts = replay_message(log, decoder=spec, prior=prior, on_step=on_step)
    log_w = np.array([b.class_log_weights for b in beliefs])
    map_means = np.array([b.mean[b.map_component] for b in beliefs])
    names = tuple(log.codebook.class_names)
    verdict = last_symbol_verdict(log, symbols, beliefs, restarts, spec.threshold)
    kept = beliefs if keep_beliefs else []
    return ReplayResult(
        spec.estimator, names, kept, np.array(seconds), log_w, map_means, prior, beliefs[-1], verdict, restarts,
        tuple(symbols), decoder=spec,
    )  # fmt: skip
