"""Class weights from the exact posterior: the hypotheses' estimator with one online SMC sampler per class.

The estimator it wraps (one iSAM2 graph per pose hypothesis, or the batched EKF) keeps the pose
hypotheses: their means and covariances, which the planner and :attr:`Receiver.estimate` read,
and the split of a class's probability between its hypotheses (each hypothesis's marginal
likelihood, eq. 15). The class posterior itself,

    ``P(m | z_1:k) = phi_m p(z_1:k | m) / sum_j phi_j p(z_1:k | j)``   (eq. 22's weights ``phi``),

comes from one :class:`~fg_motioncomm.estimators.smc.ClassSampler` per class, the particle
reference's sampler run online. A Gaussian sum per class approximates ``p(z_1:k | m)`` by its
linearised predictive densities; where the sender is close and ``h`` bends, or a class's pose
is ambiguous beyond the start's modes, that approximation is what makes confident mistakes, while
the sampler's evidence estimate is exact as the number of particles grows.

A class whose sampler loses every particle's weight (a view impossible under it to the sampler's
resolution) keeps the weight its hypotheses give it, scaled by the other classes' ratio: it is
never ruled out by a numerical accident alone.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief, normalize_log_weights
from fg_motioncomm.errors import EstimatorError
from fg_motioncomm.estimators.base import Estimator
from fg_motioncomm.estimators.ekf import step_noise
from fg_motioncomm.estimators.settings import ParticleSettings
from fg_motioncomm.estimators.smc import ClassSampler, one_blas_thread
from fg_motioncomm.geometry import Array
from fg_motioncomm.models.camera import Camera


def sampler_rng(settings: ParticleSettings, prior: GaussianMixtureBelief) -> np.random.Generator:
    """The samplers' random stream: seeded by ``settings.seed`` and the start's step.

    Every episode draws the same standard normals (common random numbers), so a replay draws the
    run's particles and two logs that differ in their last bits (a recording imported back, a
    start computed on another machine) decode alike instead of with independent Monte Carlo
    errors.
    """
    return np.random.default_rng([settings.seed, prior.k])


class ParticleWeighted:
    """An estimator whose class weights are the online SMC samplers' (module docstring).

    Parameters
    ----------
    inner : Estimator
        The pose hypotheses' estimator, started at ``prior``.
    prior : GaussianMixtureBelief
        The belief at the start (each class's components are its sampler's ``s_0`` mixture).
    waypoints : ndarray, shape (M, n + 1, 3)
        The codebook's waypoints (m).
    camera : Camera
    Q, R : ndarray, shapes (9, 9) and (2, 2)
        Process noise (rad^2, m^2) and pixel noise (px^2).
    settings : ParticleSettings
        ``count`` > 0 particles per class and the sampler's settings.
    rng : numpy.random.Generator
        Every draw of the samplers (:func:`sampler_rng` makes the one a replay draws again).
    class_names : sequence of str, optional
        For errors.
    """

    def __init__(self, inner: Estimator, prior: GaussianMixtureBelief, waypoints: Array, camera: Camera, Q: Array,
                 R: Array, settings: ParticleSettings, rng: np.random.Generator,
                 class_names: tuple[str, ...] | None = None) -> None:  # fmt: skip
        if not settings.enabled:
            raise ValueError("ParticleWeighted: settings.count is 0 (no samplers)")
        self.inner = inner
        self.name = inner.name
        self.settings = settings
        self.Q = np.asarray(Q, dtype=float)
        self.restarts = getattr(inner, "restarts", [])
        M = prior.n_classes
        names = tuple(class_names) if class_names is not None else tuple(str(m) for m in range(M))
        self._prior_lw = np.asarray(prior.class_log_weights, dtype=float)
        self.samplers: list[ClassSampler | None] = []
        for m in range(M):
            if not np.isfinite(self._prior_lw[m]):
                self.samplers.append(None)  # no pose fits the class: it has no hypothesis to weigh either
                continue
            self.samplers.append(
                ClassSampler(
                    prior, m, waypoints, camera, self.Q, R, particles=settings.count, window=settings.window,
                    moves=settings.moves, iterations=settings.iterations, rng=rng,
                    clutter_share=settings.clutter_share, name=names[m],
                )  # fmt: skip
            )
        #: per class: the sampler failed (then the hypotheses' evidence stands in for it)
        self.failed = np.zeros(M, dtype=bool)
        self._log_ev = np.where([s is None for s in self.samplers], -np.inf, 0.0)
        self._belief = prior

    @property
    def belief(self) -> GaussianMixtureBelief:
        """The hypotheses' belief with the samplers' class weights."""
        return self._belief

    @property
    def class_log_posterior(self) -> Array:
        """``log P(m | z_1:k)`` of the samplers, shape (M,)."""
        return normalize_log_weights(self._prior_lw + self._log_ev)

    def step(self, u: ArrayLike, z: ArrayLike | None, receiver_noise: ArrayLike | None = None) -> GaussianMixtureBelief:
        """Step the hypotheses and every class's sampler; the belief with the samplers' class weights."""
        inner_before = self.inner.belief.class_log_weights
        b = self.inner.step(u, z, receiver_noise)
        Q = None if receiver_noise is None else step_noise(self.Q, receiver_noise)
        zz = None if z is None else np.asarray(z, dtype=float)
        uu = np.asarray(u, dtype=float)
        with np.errstate(invalid="ignore"):  # a class the hypotheses ruled out: -inf - -inf
            gained = b.class_log_weights - inner_before  # the hypotheses' log-posterior change of this step
        inc = np.full(len(self.samplers), np.nan)
        with one_blas_thread():
            for m, sampler in enumerate(self.samplers):
                if sampler is None or self.failed[m]:
                    continue
                try:
                    inc[m] = sampler.advance(uu, zz, Q).log_increment
                    self._log_ev[m] = sampler.log_evidence
                except EstimatorError:
                    self.failed[m] = True
        live = np.flatnonzero(np.isfinite(inc))
        for m in np.flatnonzero(self.failed):
            # the hypotheses' evidence ratio to the most probable class a sampler still follows
            if live.size == 0:
                self._log_ev[m] += gained[m]
                continue
            ref = live[np.argmax(self._prior_lw[live] + self._log_ev[live])]
            self._log_ev[m] += gained[m] - gained[ref] + inc[ref]
        self._belief = self._reweighted(b)
        return self._belief

    def _reweighted(self, b: GaussianMixtureBelief) -> GaussianMixtureBelief:
        """``b`` with each class's components scaled to the samplers' class probability."""
        target = self.class_log_posterior
        have = b.class_log_weights
        classes = np.asarray(b.classes)
        lw = np.asarray(b.log_weights, dtype=float)
        with np.errstate(invalid="ignore"):
            shift = np.where(np.isfinite(have), target - have, -np.inf)
        new = lw + shift[classes]
        new = np.where(np.isnan(new), -np.inf, new)
        top = np.max(new)
        if not np.isfinite(top):
            return b  # no class keeps a hypothesis the samplers allow: the hypotheses' weights stand
        return GaussianMixtureBelief.trusted(b.mean, b.cov, normalize_log_weights(new), b.k, b.classes, b.n_classes)

    def replace_belief(self, belief: GaussianMixtureBelief, origin: ArrayLike) -> None:
        """Carry on from ``belief`` (the hypotheses change; the samplers are untouched)."""
        self.inner.replace_belief(belief, origin)
        self._belief = self._reweighted(belief)
