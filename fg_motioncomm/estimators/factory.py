"""A decoder spec made real: the estimator it names and the belief it starts from.

:func:`make_estimator` builds the spec's estimator (Algorithm 1's batched EKF or one iSAM2 graph
per hypothesis) with the spec's weights and gate; :func:`start_belief` is the Sec. IV start of
an episode log under the spec's start settings (or the log's own prior). Every runner, the
online receiver and the replay build both here, so that they decode alike.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.base import EKFEstimator, Estimator
from fg_motioncomm.estimators.decoder import DecoderSpec
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.estimators.init import initialise_belief
from fg_motioncomm.estimators.settings import StartSettings
from fg_motioncomm.geometry import Array

if TYPE_CHECKING:
    from fg_motioncomm.formats.codebook import Codebook
    from fg_motioncomm.formats.episode import EpisodeLog
    from fg_motioncomm.models.camera import Camera


def make_estimator(
    spec: DecoderSpec, codebook: Codebook, camera: Camera, Q: Array, R: Array, prior: GaussianMixtureBelief
) -> Estimator:
    """The spec's estimator for this codebook, camera and noise, started at ``prior``.

    Parameters
    ----------
    spec : DecoderSpec
        ``estimator``, ``innovation_dof``, ``outlier_gate``, (for ``isam2``) ``isam2`` and
        ``particles`` apply: with ``particles.count > 0`` the hypotheses' estimator is wrapped in
        :class:`~fg_motioncomm.estimators.particle.ParticleWeighted` (its random stream from
        :func:`~fg_motioncomm.estimators.particle.sampler_rng`, so that a replay draws alike).
    codebook : Codebook
    camera : Camera
    Q, R : ndarray, shapes (9, 9) and (2, 2)
        Process noise on ``s = (omega, t, x)`` (rad^2, m^2) and pixel noise (px^2).
    prior : GaussianMixtureBelief
        The belief at ``k = 0``.

    Returns
    -------
    Estimator
    """
    waypoints = np.asarray(codebook.waypoints)
    inner: Estimator
    if spec.estimator == "ekf":
        ekf = MultiHypothesisEKF(
            waypoints, camera=camera, Q=Q, R=R, outlier_gate=spec.outlier_gate, innovation_dof=spec.innovation_dof
        )
        inner = EKFEstimator(ekf, prior)
    else:
        from fg_motioncomm.estimators.isam2 import ISAM2Estimator

        inner = ISAM2Estimator(
            waypoints, prior, camera=camera, Q=Q, R=R, settings=spec.isam2, outlier_gate=spec.outlier_gate,
            innovation_dof=spec.innovation_dof,
        )  # fmt: skip
    if not spec.particles.enabled:
        return inner
    from fg_motioncomm.estimators.particle import ParticleWeighted, sampler_rng

    return ParticleWeighted(
        inner, prior, waypoints, camera, Q, R, spec.particles, sampler_rng(spec.particles, prior),
        class_names=tuple(codebook.class_names),
    )  # fmt: skip


def start_belief(log: EpisodeLog, start: StartSettings | None = None) -> GaussianMixtureBelief:
    """The log's prior, or the Sec. IV start from its ``init_observations`` under ``start``.

    A log's own ``prior`` is used as it is (``start`` does not apply). Otherwise the start keeps
    up to ``start.modes`` local minima of eq. 21 per class, weighed by eq. 22 with
    ``start.sigma_px`` (:func:`~fg_motioncomm.estimators.init.initialise_belief`), conditions every
    component on a level receiver when ``start.tilt_deg`` is set
    (:func:`~fg_motioncomm.estimators.tilt.condition_on_tilt`), then splits each ``start.split``
    times along its most informative direction (:func:`~fg_motioncomm.estimators.mixture.split_informative`).

    Parameters
    ----------
    log : EpisodeLog
    start : StartSettings, optional
        Default ``StartSettings()`` (the ``default`` decoder's start).

    Returns
    -------
    GaussianMixtureBelief
        The belief at ``k = 0``.

    Raises
    ------
    InputError
        A log with neither a prior nor ``init_observations``, or views the start cannot use.
    """
    start = StartSettings() if start is None else start
    if log.prior is not None:
        return log.prior
    if log.init_observations is None:
        raise InputError("prior: the log has neither a prior nor init_observations")
    waypoints = np.asarray(log.codebook.waypoints)
    prior = initialise_belief(
        waypoints, log.init_observations, log.camera, log.R, log.Q, sigma=start.sigma,
        class_names=log.codebook.class_names, modes=int(start.modes), hold_cov=log.Q_hold,
    )  # fmt: skip
    if start.tilt_std is not None:
        from fg_motioncomm.estimators.tilt import condition_on_tilt

        prior = condition_on_tilt(prior, start.tilt_std)
    if start.split:
        from fg_motioncomm.estimators.mixture import split_informative

        prior = split_informative(prior, waypoints, log.camera, log.R, int(start.split))
    return prior
