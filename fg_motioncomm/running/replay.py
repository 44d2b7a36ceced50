"""Replay a recorded episode log through an estimator: the ``fgmc replay`` API.

The belief starts from the log's ``prior`` when it has one, otherwise from the initialisation
of Sec. IV on ``init_observations``; then every ``(u, z)`` step of the log is filtered.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.base import EKFEstimator, Estimator
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.estimators.init import initialise_belief
from fg_motioncomm.formats.episode import EpisodeLog, load_episode

if TYPE_CHECKING:
    from fg_motioncomm.estimators.isam2 import ISAM2Settings

#: Estimator names accepted by :func:`make_estimator`.
ESTIMATORS = ("ekf", "isam2")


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
    if check_estimator(name) == "ekf":
        ekf = MultiHypothesisEKF(np.asarray(log.codebook.waypoints), camera=log.camera, Q=log.Q, R=log.R)
        return EKFEstimator(ekf, prior)
    from fg_motioncomm.estimators.isam2 import ISAM2Estimator

    return ISAM2Estimator(
        np.asarray(log.codebook.waypoints), prior, camera=log.camera, Q=log.Q, R=log.R, settings=isam2_settings
    )


@dataclass(frozen=True)
class ReplayResult:
    """What an estimator made of a log.

    Attributes
    ----------
    estimator : str
    class_names : tuple of str
    beliefs : list of GaussianMixtureBelief
        Beliefs after 0 (the prior), 1, ..., K steps.
    step_seconds : ndarray, shape (K,)
        Wall-clock time of each step (s).
    """

    estimator: str
    class_names: tuple[str, ...]
    beliefs: list[GaussianMixtureBelief]
    step_seconds: np.ndarray

    def to_trace(self) -> dict:
        """The ``fgmc-trace/1`` object of this replay."""
        from fg_motioncomm.formats.trace import trace_to_dict

        return trace_to_dict(self.estimator, self.class_names, self.beliefs)


def initial_belief(log: EpisodeLog) -> GaussianMixtureBelief:
    """The log's prior, or the Sec. IV initialisation from its ``init_observations``."""
    if log.prior is not None:
        return log.prior
    if log.init_observations is None:
        raise InputError("prior: the log has neither a prior nor init_observations")
    return initialise_belief(np.asarray(log.codebook.waypoints), log.init_observations, log.camera, log.R, log.Q)


def replay(
    log: EpisodeLog | str | os.PathLike[str], estimator: str = "ekf", isam2_settings: ISAM2Settings | None = None
) -> ReplayResult:
    """Run an estimator over a recorded log.

    Parameters
    ----------
    log : EpisodeLog or path
        A validated log, or the path of a ``fgmc-episode/1`` file.
    estimator : {"ekf", "isam2"}
        Which estimator to run.
    isam2_settings : ISAM2Settings, optional
        Lag, chart and relinearisation of the ``"isam2"`` estimator (default ``ISAM2Settings()``).

    Returns
    -------
    ReplayResult

    Examples
    --------
    >>> result = replay("episode.json")                     # doctest: +SKIP
    >>> result.beliefs[-1].weights                          # doctest: +SKIP
    """
    if not isinstance(log, EpisodeLog):
        log = load_episode(log)
    check_estimator(estimator)
    prior = initial_belief(log)
    est = make_estimator(estimator, log, prior, isam2_settings)
    beliefs = [prior]
    times = []
    for u, z in zip(log.controls, log.observations, strict=True):
        t0 = time.perf_counter()
        beliefs.append(est.step(u, z))
        times.append(time.perf_counter() - t0)
    return ReplayResult(estimator, tuple(log.codebook.class_names), beliefs, np.array(times))
