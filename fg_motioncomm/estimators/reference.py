"""A particle reference for the class posterior of a recorded log: the standard the estimators are judged by.

**Target.** For class ``m`` the package's own model, exactly as the estimators state it (Sec. II):
``s_0 ~ N(mu_m, Sigma_m)`` (the prior of :func:`~fg_motioncomm.estimators.factory.start_belief`: the
log's ``prior`` or the Sec. IV initialisation; with several components per class, the class's
Gaussian mixture, :class:`MixtureDensity`), ``s_k+1 = g(s_k, u_k, m) + w_k`` with
``w_k ~ N(0, Q)`` additive on ``(omega, t, x)`` (``transition``, ``sender_displacement``), and
``p(z | s) = N(z; h(s), R)`` (eq. 10, ``observe``), the camera's clutter density
``1e-3 / (W H)`` for a detection of a sender behind the camera, ``1`` for a missing detection.
The reference is ``P(m | z_1:k) = phi_m p(z_1:k | m) / sum_j phi_j p(z_1:k | j)`` for
``k = 0..K``, with ``phi`` the prior's class weights (eq. 22).

**Method.** One sequential Monte Carlo sampler per class (a resample-move particle filter with
tempering), whose product of mean incremental weights estimates ``p(z_1:k | m)`` at every step.
Each device below changes the variance, not the target (importance weights, MH acceptance), so
the result is exact as the number of particles grows:

1. *Initial particles* from a defensive mixture: with probability ``defensive_share`` the pose
   block of ``Sigma_m`` widened by ``defensive_scale`` (same mean), otherwise the prior itself;
   importance weights ``N(s_0; mu_m, Sigma_m) / q(s_0)`` keep the target the prior. The wide
   component puts particles in the prior's tails, where the truth lies when the initialisation
   fitted the wrong side of the planar ambiguity (``docs/initialisation.md``).
2. *Proposal* of ``s_k`` per particle: the linearised optimal proposal with ``h`` linearised at
   the mode of ``N(s; g(s_k-1), Q) p(z_k | s)`` found by ``iterations - 1`` Gauss-Newton steps
   from ``g(s_k-1)`` (the iterated EKF, :func:`linearised_proposal`; pixel noise inflated
   1.5 x), mixed 90/10 with the plain transition; the incremental weight
   ``r = N(s_k; g, Q) p(z_k | s_k) / q(s_k | s_k-1)`` is exact. Linearised at ``g(s_k-1)``
   alone (``iterations=1``, the EKF's point) the proposal missed where the sender is close
   and ``h`` bends: on 30 model-world logs two 10 000-particle runs agreed on the MAP class at
   94.9 % of steps, with 3 points 99.4 % (``docs/estimators.md``).
3. *Adaptive tempering* of that weight where it is uneven: the bridge
   ``pi_phi = pi_k-1 q r^phi`` with ``phi`` raised from 0 to 1 in stages, each as far as keeps
   the effective sample size at ``ess_target N`` (bisection). A detection that the proposal
   misses is absorbed in several small steps instead of leaving a few particles all the weight.
4. *Moves* after every resampling (each stage with ``phi < 1``, and at ``phi = 1`` when the
   ESS fell below N / 2): ``moves`` Metropolis-Hastings updates of the newest ``window``
   states jointly, targeting the bridge's path posterior
   ``p(s_0) prod N(s_j+1; g(s_j), Q) prod p(z_j | s_j) x (newest state's bridge factor)`` given
   the state before the window. The proposal is preconditioned Crank-Nicolson around the
   Gaussian fitted to the window's particles (regressed on that fixed state), with its step
   adapted towards 25 % acceptance. The Gaussian that moves one half of the particles is fitted
   to the other half (split by ancestor): fitted to all, each particle's own value would enter
   its kernel, and that bias (measured: -0.3 to -1 nats of log-evidence after 30 steps at
   2000 particles, growing with the window) is gone with the split.

A step without observation only propagates. Cost: about
``iterations + stages x (1 + moves x (window + iterations))`` evaluations of ``h`` and its
Jacobian for ``particles`` states per step and class (numpy, vectorised over the
particles; set ``OPENBLAS_NUM_THREADS=1``: its threads make these small products 3 x slower).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.factory import start_belief
from fg_motioncomm.estimators.smc import (
    DEFAULT_DEFENSIVE_SCALE,
    DEFAULT_DEFENSIVE_SHARE,
    DEFAULT_ESS_TARGET,
    DEFAULT_ITERATIONS,
    DEFAULT_MOVES,
    DEFAULT_PARTICLES,
    DEFAULT_WINDOW,
    ClassSampler,
    GaussianDensity,
    MixtureDensity,
    check_float,
    check_int,
    linearised_proposal,
    one_blas_thread,
    pcn_proposal,
    systematic_resample,
)
from fg_motioncomm.formats.episode import EpisodeLog, load_episode
from fg_motioncomm.geometry import Array


@dataclass(frozen=True, eq=False)
class ReferencePosterior:
    """The reference class posterior of one log, with the sampler's diagnostics.

    Attributes
    ----------
    log_posterior : ndarray, shape (K + 1, M)
        ``log P(m | z_1:k)``, normalised per step; row 0 is the prior's class weights.
    log_evidence : ndarray, shape (K + 1, M)
        Estimated ``log p(z_1:k | m)`` (nats); row 0 is 0.
    ess : ndarray, shape (K + 1, M)
        Smallest effective sample size / N of the step's weights (over its tempering stages,
        before resampling; at least ``ess_target`` by construction wherever a stage was
        needed, so the stages and acceptance rates say more about a hard step); row 0: of the
        initial importance weights; 1 at a step without observation.
    stages : ndarray of int, shape (K + 1, M)
        Tempering stages of each step (0 without observation and at row 0).
    acceptance : ndarray, shape (K + 1, M)
        Mean Metropolis-Hastings acceptance rate of the step's moves (NaN where none ran).
    particles : int
        Particles per class.
    seconds : float
        Wall time of the computation (s).
    """

    log_posterior: Array
    log_evidence: Array
    ess: Array
    stages: Array
    acceptance: Array
    particles: int
    seconds: float

    @property
    def probabilities(self) -> Array:
        """``P(m | z_1:k)``, shape (K + 1, M)."""
        return np.exp(self.log_posterior)

    @property
    def min_ess(self) -> float:
        """Smallest ESS / N over steps and classes."""
        return float(np.min(self.ess))



def reference_posterior(
    log: EpisodeLog | str | os.PathLike[str],
    rng: np.random.Generator,
    *,
    particles: int = DEFAULT_PARTICLES,
    window: int = DEFAULT_WINDOW,
    moves: int = DEFAULT_MOVES,
    ess_target: float = DEFAULT_ESS_TARGET,
    defensive_share: float = DEFAULT_DEFENSIVE_SHARE,
    defensive_scale: float = DEFAULT_DEFENSIVE_SCALE,
    iterations: int = DEFAULT_ITERATIONS,
    prior: GaussianMixtureBelief | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ReferencePosterior:
    """The reference class posterior of a log, by one resample-move SMC sampler per class.

    Parameters
    ----------
    log : EpisodeLog or path
        A validated log or the path of a ``fgmc-episode/1`` file, with at least one step.
    rng : numpy.random.Generator
        Every draw comes from it (the classes in order).
    particles : int
        Particles per class, >= 2. The run-to-run spread falls like ``1 / sqrt(particles)``.
    window : int
        Newest states the Metropolis-Hastings updates move jointly, >= 1.
    moves : int
        Updates of the window after each resampling, >= 0 (0: no moves, a tempered particle
        filter).
    ess_target : float
        Effective sample size share, in (0, 1), that each tempering stage keeps.
    defensive_share : float
        Share of initial particles from the widened prior, in [0, 1).
    defensive_scale : float
        Standard-deviation factor, >= 1, of that component's pose block.
    iterations : int
        Linearisation points of the proposal, >= 1 (1: at the prediction, the EKF's; more:
        Gauss-Newton steps towards each particle's posterior mode, the iterated EKF).
    prior : GaussianMixtureBelief, optional
        The prior (default: :func:`~fg_motioncomm.estimators.factory.start_belief` of the log).
    progress : callable, optional
        Called as ``progress(m, M)`` after class ``m`` (0-based) is done.

    Returns
    -------
    ReferencePosterior

    Raises
    ------
    InputError
        A bad parameter or log (one line naming it).
    EstimatorError
        Every particle of a class lost its weight (the log is impossible under that class to
        the sampler's resolution).

    Examples
    --------
    >>> ref = reference_posterior("episode.json", np.random.default_rng(0))   # doctest: +SKIP
    >>> ref.probabilities[-1]                                                  # doctest: +SKIP
    """
    n = check_int("particles", particles, 2)
    window = check_int("window", window, 1)
    moves = check_int("moves", moves, 0)
    ess_target = check_float("ess_target", ess_target, 0.0, 1.0)
    if ess_target >= 1.0:
        raise InputError(f"ess_target: must be in (0, 1), got {ess_target!r}")
    defensive_share = check_float("defensive_share", defensive_share, 0.0, 1.0, low_open=False)
    if defensive_share >= 1.0:
        raise InputError(f"defensive_share: must be in [0, 1), got {defensive_share!r}")
    defensive_scale = check_float("defensive_scale", defensive_scale, 1.0, math.inf, low_open=False)
    iterations = check_int("iterations", iterations, 1)
    if not isinstance(rng, np.random.Generator):
        raise InputError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    if not isinstance(log, EpisodeLog):
        log = load_episode(log)
    if log.K == 0:
        raise InputError("log: steps: the log has no steps")
    if prior is None:
        prior = start_belief(log)
    M = log.codebook.M
    if prior.n_classes != M:
        raise InputError(f"prior: has {prior.n_classes} classes, the codebook {M}")
    t0 = time.perf_counter()
    K1 = log.K + 1
    class_lw = np.asarray(prior.class_log_weights, dtype=float)
    waypoints = np.asarray(log.codebook.waypoints, dtype=float)
    log_ev, ess = np.zeros((K1, M)), np.ones((K1, M))
    stages, acceptance = np.zeros((K1, M), dtype=int), np.full((K1, M), math.nan)
    for m in range(M):
        if not np.isfinite(class_lw[m]):
            # no pose fits the class (the initialisation gave it no component, or weight 0): no sampler
            log_ev[:, m], ess[:, m], acceptance[:, m] = -np.inf, 0.0, 0.0
            if progress is not None:
                progress(m, M)
            continue
        with one_blas_thread():
            sampler = ClassSampler(
                prior, m, waypoints, log.camera, log.Q, log.R, particles=n, window=window, moves=moves,
                ess_target=ess_target, defensive_share=defensive_share, defensive_scale=defensive_scale,
                iterations=iterations, rng=rng, name=log.codebook.class_names[m],
            )  # fmt: skip
            ess[0, m] = sampler.initial_ess
            for k in range(1, K1):
                st = sampler.advance(log.controls[k - 1], log.observations[k - 1])
                log_ev[k, m] = sampler.log_evidence
                ess[k, m], stages[k, m], acceptance[k, m] = st.ess, st.stages, st.acceptance
        if progress is not None:
            progress(m, M)
    lp = class_lw[None, :] + log_ev
    lp -= np.logaddexp.reduce(lp, axis=1, keepdims=True)
    return ReferencePosterior(
        log_posterior=lp,
        log_evidence=log_ev,
        ess=ess,
        stages=stages,
        acceptance=acceptance,
        particles=n,
        seconds=time.perf_counter() - t0,
    )


def kl_from_reference(reference: ArrayLike, log_weights: ArrayLike) -> Array:
    """``KL(reference || estimator)`` per step (nats).

    Parameters
    ----------
    reference : array-like, shape (S, M)
        Reference class probabilities per step.
    log_weights : array-like, shape (S, M)
        The estimator's normalised log class weights per step.

    Returns
    -------
    ndarray, shape (S,)
        ``sum_m p_m (log p_m - log q_m)``; terms with ``p_m = 0`` are 0.
    """
    p = np.asarray(reference, dtype=float)
    lq = np.asarray(log_weights, dtype=float)
    if p.shape != lq.shape or p.ndim != 2:
        raise InputError(f"log_weights: expected the reference's shape {p.shape}, got {lq.shape}")
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0.0, p * (np.log(np.where(p > 0.0, p, 1.0)) - lq), 0.0)
    return np.sum(terms, axis=1)


def map_agreement(a: ArrayLike, b: ArrayLike) -> Array:
    """Per step whether two class distributions (S, M), probabilities or log-weights, share the MAP class; (S,)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.shape != b.shape or a.ndim != 2:
        raise InputError(f"map_agreement: expected two arrays of one shape (S, M), got {a.shape} and {b.shape}")
    return np.argmax(a, axis=1) == np.argmax(b, axis=1)


def total_variation(p: ArrayLike, q: ArrayLike) -> Array:
    """``1/2 sum_m |p_m - q_m|`` per step of two class distributions (S, M); (S,)."""
    p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
    if p.shape != q.shape or p.ndim != 2:
        raise InputError(f"total_variation: expected two arrays of one shape (S, M), got {p.shape} and {q.shape}")
    return 0.5 * np.sum(np.abs(p - q), axis=1)


__all__ = [
    "ReferencePosterior",
    "reference_posterior",
    "kl_from_reference",
    "map_agreement",
    "total_variation",
    # the sampler's pieces, for the tests and examples that read them here
    "DEFAULT_ITERATIONS",
    "DEFAULT_PARTICLES",
    "GaussianDensity",
    "MixtureDensity",
    "linearised_proposal",
    "pcn_proposal",
    "systematic_resample",
]
