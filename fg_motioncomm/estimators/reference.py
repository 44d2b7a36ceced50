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
from fg_motioncomm.errors import EstimatorError, InputError
from fg_motioncomm.estimators.factory import start_belief
from fg_motioncomm.formats.episode import EpisodeLog, load_episode
from fg_motioncomm.geometry import Array
from fg_motioncomm.models.camera import Camera
from fg_motioncomm.models.joint import observe, observe_jacobian, transition
from fg_motioncomm.models.sender import sender_displacement

#: Default particles per class (the run-to-run spread of ``docs/estimators.md``'s reference section).
DEFAULT_PARTICLES = 10000
#: Default number of newest states the Metropolis-Hastings updates move. A longer window mixed
#: worse per second on the hard logs (window 4, 2 moves, 4000 particles: 93 % MAP agreement
#: between runs on a log where window 2, 1 move, 8000 particles gave 100 % in less time).
DEFAULT_WINDOW = 2
#: Default Metropolis-Hastings updates of the window after each resampling.
DEFAULT_MOVES = 1
#: Default effective sample size share each tempering stage keeps.
DEFAULT_ESS_TARGET = 0.5
#: Default share and pose-covariance widening of the initial proposal's defensive component.
DEFAULT_DEFENSIVE_SHARE = 0.2
DEFAULT_DEFENSIVE_SCALE = 3.0
#: Share of the proposal's draws from the plain transition (a defensive mixture), and the
#: pixel-noise inflation of its EKF-linearised component.
PROPOSAL_TRANSITION_SHARE = 0.1
PROPOSAL_R_INFLATION = 1.5
#: Default linearisation points of the proposal: 1 is the EKF's (at the prediction), more are
#: Gauss-Newton steps towards the mode of ``N(s; g, Q) p(z | s)`` (the iterated EKF; the
#: gradient there falls by two orders of magnitude per step, ``tests/test_reference.py``).
DEFAULT_ITERATIONS = 3
#: Acceptance rate the pCN step ``beta`` is steered towards, and its limits.
TARGET_ACCEPTANCE = 0.25
_BETA_LIMITS = (1e-3, 1.0)
#: Most tempering stages of one step (a guard: the adaptive rule needs far fewer).
MAX_STAGES = 2000
LOG_2PI = math.log(2.0 * math.pi)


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


def _check_int(name: str, value: object, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise InputError(f"{name}: must be an integer >= {low}, got {value!r}")
    return int(value)


def _check_float(name: str, value: object, low: float, high: float, *, low_open: bool = True) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{name}: must be a number, got {value!r}") from None
    if not math.isfinite(v) or v > high or (v <= low if low_open else v < low):
        bracket = "(" if low_open else "["
        raise InputError(f"{name}: must be in {bracket}{low:g}, {high:g}], got {value!r}")
    return v


def _logsumexp(a: Array) -> float:
    """``log(sum(exp(a)))`` of a 1-d array, ``-inf`` if every entry is ``-inf``."""
    top = float(np.max(a))
    return top + math.log(float(np.sum(np.exp(a - top)))) if math.isfinite(top) else -math.inf


def _ess_share(log_w: Array) -> float:
    """Effective sample size / N of unnormalised log-weights (N,)."""
    w = np.exp(log_w - np.max(log_w))
    return float(np.sum(w) ** 2 / np.sum(w * w) / w.size)


def systematic_resample(log_w: Array, rng: np.random.Generator) -> Array:
    """Indices (N,) of a systematic resample of the normalised log-weights ``log_w`` (N,)."""
    c = np.cumsum(np.exp(log_w))
    c /= c[-1]
    idx = np.searchsorted(c, (rng.random() + np.arange(log_w.size)) / log_w.size, side="left")
    return np.minimum(idx, log_w.size - 1)


class GaussianDensity:
    """``log N(x; mean, cov)`` for rows ``x`` (N, n), with the Cholesky factor kept for draws.

    Parameters
    ----------
    cov : ndarray, shape (n, n)
        Symmetric positive definite.
    """

    def __init__(self, cov: Array) -> None:
        self.cov = np.asarray(cov, dtype=float)
        self.chol = np.linalg.cholesky(self.cov)
        self._inv_chol_t = np.linalg.inv(self.chol).T  # rows @ L^-T: whitened rows
        self.log_norm = -0.5 * self.cov.shape[0] * LOG_2PI - float(np.sum(np.log(np.diag(self.chol))))

    def log_pdf(self, x: Array, mean: Array) -> Array:
        """Log-density per row of ``x`` (N, n) around ``mean`` (N, n) or (n,); shape (N,)."""
        e = (x - mean) @ self._inv_chol_t
        return self.log_norm - 0.5 * np.einsum("ij,ij->i", e, e)

    def draw(self, n: int, rng: np.random.Generator) -> Array:
        """``n`` draws of ``N(0, cov)``, shape (n, dim)."""
        return rng.standard_normal((n, self.cov.shape[0])) @ self.chol.T


class MixtureDensity:
    """A Gaussian mixture's log-density and draws: one class's components of the prior.

    Parameters
    ----------
    means : ndarray, shape (C, n)
    covs : ndarray, shape (C, n, n)
        Symmetric positive definite.
    log_weights : ndarray, shape (C,)
        Normalised within the class (log-sum-exp 0).
    """

    def __init__(self, means: Array, covs: Array, log_weights: Array) -> None:
        self.means = np.asarray(means, dtype=float)
        self.parts = [GaussianDensity(c) for c in np.asarray(covs, dtype=float)]
        self.log_weights = np.asarray(log_weights, dtype=float)

    def log_pdf(self, x: Array) -> Array:
        """Log-density per row of ``x`` (N, n); shape (N,)."""
        terms = [lw + g.log_pdf(x, mu) for lw, g, mu in zip(self.log_weights, self.parts, self.means, strict=True)]
        return terms[0] if len(terms) == 1 else np.logaddexp.reduce(np.stack(terms), axis=0)

    def draw(self, n: int, rng: np.random.Generator) -> Array:
        """``n`` draws, shape (n, dim): a component by its weight, then its Gaussian (one component: no pick)."""
        if len(self.parts) == 1:
            return self.means[0] + self.parts[0].draw(n, rng)
        pick = rng.choice(len(self.parts), size=n, p=np.exp(self.log_weights - np.logaddexp.reduce(self.log_weights)))
        chol = np.stack([g.chol for g in self.parts])[pick]  # (n, dim, dim): each draw's own component
        return self.means[pick] + np.einsum("nij,nj->ni", chol, rng.standard_normal((n, self.means.shape[1])))


def pixel_log_likelihood(s: Array, z: Array, camera: Camera, pixel: GaussianDensity) -> Array:
    """``log p(z | s)`` per state ``s`` (N, 9): ``N(z; h(s), R)`` in front of the camera, clutter behind; (N,)."""
    zh, depth = observe(s, camera)
    with np.errstate(invalid="ignore", over="ignore"):
        ll = pixel.log_pdf(zh, z)
    ll = np.where(depth > camera.min_depth, ll, camera.clutter_log_density())
    return np.where(np.isnan(ll), -np.inf, ll)


def _jittered_chol(cov: Array) -> Array:
    """Cholesky factor of a sample covariance (n, n), with a small diagonal jitter if it is singular."""
    cov = 0.5 * (cov + cov.T)
    jitter = 1e-12 * max(float(np.trace(cov)) / cov.shape[0], 1e-300)
    for _ in range(12):
        try:
            return np.linalg.cholesky(cov + jitter * np.eye(cov.shape[0]))
        except np.linalg.LinAlgError:
            jitter *= 100.0
    return np.sqrt(max(float(np.trace(cov)) / cov.shape[0], 1e-12)) * np.eye(cov.shape[0])


def pcn_proposal(
    x: Array,
    x_fit: Array,
    beta: float,
    rng: np.random.Generator,
    anchor: Array | None = None,
    anchor_fit: Array | None = None,
) -> tuple[Array, Array]:
    """Preconditioned Crank-Nicolson proposals around a Gaussian fitted to other particles.

    The reference Gaussian ``N(m, C)`` is fitted to ``x_fit``; with anchors, ``m`` is the linear
    regression of ``x`` on its anchor (fitted on ``(x_fit, anchor_fit)``) and ``C`` the residual
    covariance. ``x' = m + sqrt(1 - beta^2) (x - m) + beta L xi`` (``L L^T = C``,
    ``xi ~ N(0, I)``) is reversible with respect to ``N(m, C)``, so a Metropolis-Hastings
    step for a target ``pi`` accepts with ``log pi(x') - log pi(x) + log_correction``,
    ``log_correction = log N(x; m, C) - log N(x'; m, C)``. The kernel leaves ``pi`` invariant
    for any ``N(m, C)`` that does not depend on ``x``: hence fitted to *other* particles.

    Parameters
    ----------
    x : ndarray, shape (N, d)
        The particles to move.
    x_fit : ndarray, shape (F, d)
        The particles the Gaussian is fitted to (F > d for a full-rank fit; a singular fit is
        jittered).
    beta : float
        Step in (0, 1]; 1 gives an independence sampler.
    rng : numpy.random.Generator
    anchor, anchor_fit : ndarray, shape (N, a) and (F, a), optional
        Fixed conditioning values of ``x`` and ``x_fit``.

    Returns
    -------
    proposal : ndarray, shape (N, d)
    log_correction : ndarray, shape (N,)
    """
    n, d = x.shape
    nf = x_fit.shape[0]
    mean_x = x_fit.mean(axis=0)
    if anchor is not None and anchor_fit is not None:
        mean_a = anchor_fit.mean(axis=0)
        da, dx = anchor_fit - mean_a, x_fit - mean_x
        caa = da.T @ da / nf + 1e-12 * np.eye(da.shape[1])
        B = np.linalg.solve(caa, (dx.T @ da / nf).T).T  # (d, a): the regression on the anchor
        res = dx - da @ B.T
        m = mean_x + (anchor - mean_a) @ B.T
    else:
        res = x_fit - mean_x
        m = np.broadcast_to(mean_x, x.shape)
    chol = _jittered_chol(res.T @ res / nf)
    inv_t = np.linalg.inv(chol).T
    prop = m + math.sqrt(1.0 - beta * beta) * (x - m) + beta * rng.standard_normal((n, d)) @ chol.T
    wc = (x - m) @ inv_t
    wp = (prop - m) @ inv_t
    return prop, 0.5 * (np.einsum("ij,ij->i", wp, wp) - np.einsum("ij,ij->i", wc, wc))


def linearised_proposal(
    f: Array, z: Array, camera: Camera, Q: Array, Rp: Array, iterations: int = DEFAULT_ITERATIONS
) -> tuple[Array, Array, Array, Array, Array]:
    """The linearised optimal proposal ``q(s | s_k-1) = N(mu, Sigma)``: eq. 12 with eq. 17 per particle.

    ``Sigma^-1 = Q^-1 + G^T Rp^-1 G`` and ``mu = f + gain innov``: the Kalman update of
    ``N(f, Q)`` by ``z`` with ``h`` linearised at a point ``x``, ``h(s) ~ h(x) + G (s - x)``.
    The first point is ``f`` (the EKF's linearisation); each of ``iterations - 1`` Gauss-Newton
    steps moves it to the last ``mu`` (the iterated EKF), per particle only while ``h`` stays
    defined there (in front of the camera, finite). Every piece depends on ``f`` and ``z``
    alone, so ``q`` is an exact density of ``s`` given ``s_k-1``.

    Parameters
    ----------
    f : ndarray, shape (N, 9)
        Transition means ``g(s_k-1, u_k-1, m)``.
    z : ndarray, shape (2,)
        The detection (px).
    camera : Camera
    Q : ndarray, shape (9, 9)
        Process noise.
    Rp : ndarray, shape (2, 2)
        The proposal's pixel noise (px^2).
    iterations : int
        Linearisation points, >= 1 (default :data:`DEFAULT_ITERATIONS`).

    Returns
    -------
    ok : ndarray of bool, shape (N,)
        Where ``h`` could be linearised (elsewhere the other pieces are 0).
    G : ndarray, shape (N, 2, 9)
        ``dh/ds`` at the last point.
    gain : ndarray, shape (N, 9, 2)
        ``Q G^T S^-1`` with ``S = G Q G^T + Rp``.
    S_inv : ndarray, shape (N, 2, 2)
    innov : ndarray, shape (N, 2)
        ``z - h(x) - G (f - x)`` (px).
    """
    x = f
    out: list[Array] | None = None
    for it in range(iterations):
        zh, depth = observe(x, camera)
        ok = (depth > camera.min_depth) & np.all(np.isfinite(zh), axis=-1)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            G = observe_jacobian(x, camera)
            ok &= np.all(np.isfinite(G), axis=(-2, -1))
        G = np.where(ok[:, None, None], G, 0.0)
        GQ = G @ Q
        S = GQ @ np.swapaxes(G, -1, -2) + Rp
        det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
        S_inv = np.stack([S[:, 1, 1], -S[:, 0, 1], -S[:, 1, 0], S[:, 0, 0]], axis=-1).reshape(-1, 2, 2)
        S_inv /= det[:, None, None]
        gain = np.swapaxes(GQ, -1, -2) @ S_inv
        with np.errstate(invalid="ignore"):
            innov = np.where(ok[:, None], z - zh - np.einsum("nij,nj->ni", G, f - x), 0.0)
        pieces = [ok, G, gain, S_inv, innov]
        if out is None:
            out = pieces
        else:  # the new point where h is defined there, the previous one elsewhere
            pieces[0] = ok | out[0]
            out = [np.where(ok.reshape((-1,) + (1,) * (a.ndim - 1)), a, b) for a, b in zip(pieces, out, strict=True)]
        if it + 1 < iterations:
            x = f + np.einsum("nij,nj->ni", out[2], out[4])
    assert out is not None
    return out[0], out[1], out[2], out[3], out[4]


@dataclass
class _ClassRun:
    """Per-step results of one class's sampler (k = 0..K)."""

    log_evidence: Array
    ess: Array
    stages: Array
    acceptance: Array


class _ClassSampler:
    """The SMC sampler of one class (see the module docstring); states of the live window only.

    ``S[:, j]`` is particle i's state ``s_j`` and ``G[:, j] = g(s_j-1, u_j-1, m)`` its transition
    mean, ``L[:, j] = log p(z_j | s_j)`` (0 without observation) and ``LQ[:, k]`` the proposal's
    ``log q(s_k | s_k-1)`` of the newest state. Only the columns of the moved
    window and the fixed state before it are resampled and read; older columns are stale.
    """

    def __init__(self, log: EpisodeLog, prior: GaussianMixtureBelief, m: int, n: int, window: int, moves: int,
                 ess_target: float, defensive_share: float, defensive_scale: float, iterations: int,
                 rng: np.random.Generator) -> None:  # fmt: skip
        self.log, self.m, self.n, self.rng = log, m, n, rng
        self.iterations = iterations
        self.window, self.moves, self.ess_target = window, moves, ess_target
        self.camera = log.camera
        self.q = GaussianDensity(np.asarray(log.Q, dtype=float))
        self.pixel = GaussianDensity(np.asarray(log.R, dtype=float))
        self.pixel_p = GaussianDensity(PROPOSAL_R_INFLATION * np.asarray(log.R, dtype=float))
        waypoints = np.asarray(log.codebook.waypoints, dtype=float)
        self.disp = [sender_displacement(waypoints, k)[m] for k in range(log.K)]
        self.u = [np.asarray(u, dtype=float) for u in log.controls]
        self.z = [None if z is None else np.asarray(z, dtype=float) for z in log.observations]
        idx = prior.components_of(m)  # the class's components (one with the paper's prior)
        lw = np.asarray(prior.log_weights, dtype=float)[idx]
        lw = lw - np.logaddexp.reduce(lw)
        covs = np.asarray(prior.cov, dtype=float)[idx]
        wide_covs = covs.copy()
        wide_covs[:, :6, :] *= defensive_scale
        wide_covs[:, :, :6] *= defensive_scale  # pose block x scale^2, pose-sender cross terms x scale
        means = np.asarray(prior.mean, dtype=float)[idx]
        self.prior = MixtureDensity(means, covs, lw)
        self.wide = MixtureDensity(means, wide_covs, lw)
        self.defensive_share = defensive_share
        K = log.K
        self.S = np.zeros((n, K + 1, 9))
        self.G = np.zeros((n, K + 1, 9))
        self.L = np.zeros((n, K + 1))
        self.LQ = np.zeros((n, K + 1))
        self.beta = 0.5  # pCN step, adapted towards TARGET_ACCEPTANCE
        self.ancestors = np.arange(n)  # of the last resampling: the two halves of the moves

    # -- densities of the path posterior ------------------------------------------------------
    def _g(self, s: Array, j: int) -> Array:
        """``g(s_j, u_j, m)``: the transition mean of ``s_j+1``, shape (N, 9)."""
        return transition(s, self.u[j], self.disp[j])

    def _loglik(self, s: Array, j: int) -> Array:
        """``log p(z_j | s_j)`` (N,): the observation of state j is ``log.observations[j - 1]``."""
        z = self.z[j - 1] if j >= 1 else None
        if z is None:
            return np.zeros(s.shape[0])
        return pixel_log_likelihood(s, z, self.camera, self.pixel)

    # -- the algorithm --------------------------------------------------------------------------
    def initialise(self) -> float:
        """Draw ``s_0`` from the defensive mixture; returns the log importance weights' ESS / N."""
        n, rng = self.n, self.rng
        wide = rng.random(n) < self.defensive_share
        s0 = np.where(wide[:, None], self.wide.draw(n, rng), self.prior.draw(n, rng))
        log_p = self.prior.log_pdf(s0)
        if self.defensive_share > 0.0:
            log_q = np.logaddexp(
                math.log1p(-self.defensive_share) + log_p,
                math.log(self.defensive_share) + self.wide.log_pdf(s0),
            )
        else:
            log_q = log_p
        self.S[:, 0] = s0
        self.log_w = log_p - log_q
        self.log_w -= _logsumexp(self.log_w)
        return _ess_share(self.log_w)

    def _resample(self, lo: int, k: int) -> None:
        self.ancestors = idx = systematic_resample(self.log_w, self.rng)
        a = max(lo - 1, 0)
        self.S[:, a : k + 1] = self.S[idx, a : k + 1]
        self.G[:, a : k + 1] = self.G[idx, a : k + 1]
        self.L[:, a : k + 1] = self.L[idx, a : k + 1]
        self.LQ[:, k] = self.LQ[idx, k]
        self.log_w = np.full(self.n, -math.log(self.n))

    def _linearise(self, f: Array, k: int) -> tuple[Array, Array, Array, Array, Array]:
        """:func:`linearised_proposal` at the predictions ``f`` (N, 9) for ``z_k``."""
        return linearised_proposal(f, self.z[k - 1], self.camera, self.q.cov, self.pixel_p.cov, self.iterations)

    def _proposal_log_pdf(self, s: Array, f: Array, k: int) -> Array:
        """``log q(s_k | s_k-1)`` (N,) of states ``s`` (N, 9) for predictions ``f = g(s_k-1)`` (N, 9)."""
        ok, G, gain, S_inv, innov = self._linearise(f, k)
        return self._mixture_log_pdf(s, f, ok, G, gain, S_inv, innov)

    def _mixture_log_pdf(self, s: Array, f: Array, ok: Array, G: Array, gain: Array, S_inv: Array,
                         innov: Array) -> Array:  # fmt: skip
        # N(s; mu, Sigma) with mu = f + gain innov, Sigma^-1 = Q^-1 + G^T Rp^-1 G and
        # log det Sigma = log det Q + log det Rp - log det S: the Q part and the Rp part
        log_trans = self.q.log_pdf(s, f)
        dm = s - f - np.einsum("nij,nj->ni", gain, innov)
        Gd = np.einsum("nij,nj->ni", G, dm)
        logdet_s_inv = np.log(S_inv[:, 0, 0] * S_inv[:, 1, 1] - S_inv[:, 0, 1] * S_inv[:, 1, 0])
        log_lin = self.q.log_pdf(dm, 0.0) + self.pixel_p.log_pdf(Gd, 0.0) + LOG_2PI - 0.5 * logdet_s_inv
        mixture = np.logaddexp(math.log1p(-PROPOSAL_TRANSITION_SHARE) + log_lin,
                               math.log(PROPOSAL_TRANSITION_SHARE) + log_trans)  # fmt: skip
        return np.where(ok, mixture, log_trans)

    def _propose(self, f: Array, k: int) -> tuple[Array, Array]:
        """Draw ``s_k`` around the predictions ``f`` (N, 9); returns it and ``log q(s_k | s_k-1)`` (N,)."""
        n, rng = self.n, self.rng
        ok, G, gain, S_inv, innov = self._linearise(f, k)
        w = self.q.draw(n, rng)
        v = self.pixel_p.draw(n, rng)
        # Matheron's rule: f + w + gain (innov - G w - v) is a draw of N(mu, Sigma)
        s_lin = f + w + np.einsum("nij,nj->ni", gain, innov - np.einsum("nij,nj->ni", G, w) - v)
        from_transition = (rng.random(n) < PROPOSAL_TRANSITION_SHARE) | ~ok
        s_new = np.where(from_transition[:, None], f + w, s_lin)
        return s_new, self._mixture_log_pdf(s_new, f, ok, G, gain, S_inv, innov)

    def _log_target(self, X: Array, Gx: Array, Lx: Array, Qx: Array, lo: int, phi: float) -> Array:
        """Log of the bridge density's factors that involve the window ``lo..k`` (N,).

        ``X``, ``Gx`` (N, J, 9) are the window's states and transition means (``Gx[:, 0]``
        ``= g(s_lo-1)``, unused when ``lo = 0``), ``Lx`` (N, J) their log-likelihoods and ``Qx``
        (N,) the proposal's log-density of the newest state (read only when ``phi < 1``). The
        newest state enters as ``q^(1 - phi) (N(s_k; g, Q) p(z_k | s_k))^phi``.
        """
        left = self.prior.log_pdf(X[:, 0]) if lo == 0 else self.q.log_pdf(X[:, 0], Gx[:, 0])
        trans = [self.q.log_pdf(X[:, i], Gx[:, i]) for i in range(1, X.shape[1])]
        out = left + sum(trans) + np.sum(Lx[:, :-1], axis=1) + phi * Lx[:, -1]
        if phi < 1.0:
            newest = trans[-1] if trans else left
            out = out + (1.0 - phi) * (Qx - newest)
        return out

    def _window_move(self, lo: int, k: int, phi: float, fit: Array, move: Array) -> float:
        """One preconditioned Crank-Nicolson MH update of the window ``s_lo..s_k`` of the particles ``move``.

        The reference Gaussian is the joint Gaussian of the window over the particles ``fit``
        (disjoint from ``move``, so that no particle's kernel depends on its own value), conditioned
        on the fixed ``g(s_lo-1)`` by a linear regression on it when ``lo > 0``. The pCN proposal
        ``x' = m + sqrt(1 - beta^2) (x - m) + beta L xi`` is reversible with respect to that
        Gaussian ``N(m, L L^T)``, so the acceptance ratio is
        ``pi(x') N(x; m, L L^T) / (pi(x) N(x'; m, L L^T))``: exact for any reference Gaussian.
        Returns the acceptance rate.
        """
        J = k - lo + 1
        ids = np.flatnonzero(move)
        n = ids.size
        X = self.S[ids, lo : k + 1]
        anchors = (self.G[ids, lo], self.G[fit, lo]) if lo > 0 else (None, None)
        prop, log_correction = pcn_proposal(
            X.reshape(n, 9 * J), self.S[fit, lo : k + 1].reshape(-1, 9 * J), self.beta, self.rng, *anchors
        )
        P = prop.reshape(n, J, 9)
        GP = np.empty_like(P)
        GP[:, 0] = self.G[ids, lo]
        for i in range(1, J):
            GP[:, i] = self._g(P[:, i - 1], lo + i - 1)
        LP = np.zeros((n, J))
        for i in range(J):
            j = lo + i
            if j >= 1 and self.z[j - 1] is not None:
                LP[:, i] = self._loglik(P[:, i], j)
        QP = self._proposal_log_pdf(P[:, -1], GP[:, -1], k) if phi < 1.0 else self.LQ[ids, k]
        with np.errstate(invalid="ignore"):
            log_ratio = (
                self._log_target(P, GP, LP, QP, lo, phi)
                - self._log_target(X, self.G[ids, lo : k + 1], self.L[ids, lo : k + 1], self.LQ[ids, k], lo, phi)
                + log_correction
            )
        log_ratio = np.where(np.isnan(log_ratio), -np.inf, log_ratio)
        accept = np.log(self.rng.random(n)) < log_ratio
        acc = ids[accept]
        self.S[acc, lo : k + 1] = P[accept]
        self.G[acc, lo + 1 : k + 1] = GP[accept, 1:]
        self.L[acc, lo : k + 1] = LP[accept]
        self.LQ[acc, k] = QP[accept]
        return float(np.mean(accept))

    def _move(self, k: int, phi: float) -> float:
        """``moves`` window updates of ``max(0, k - window + 1) .. k``; mean acceptance rate.

        The particles are split in two halves by their ancestor (the copies of one resampled
        particle stay together); each half is moved with the Gaussian fitted to the other.
        """
        lo = max(0, k - self.window + 1)
        half = self.ancestors % 2 == 0
        if min(int(half.sum()), int((~half).sum())) < 2:
            return math.nan  # all copies of one ancestor: nothing to fit a Gaussian to
        rates = []
        for _ in range(self.moves):
            rate = 0.5 * (self._window_move(lo, k, phi, half, ~half) + self._window_move(lo, k, phi, ~half, half))
            self.beta = min(max(self.beta * math.exp(rate - TARGET_ACCEPTANCE), _BETA_LIMITS[0]), _BETA_LIMITS[1])
            rates.append(rate)
        return float(np.mean(rates)) if rates else math.nan

    def _next_phi(self, phi: float, r: Array) -> float:
        """Largest ``phi' <= 1`` whose reweighting by ``r^(phi' - phi)`` keeps ESS / N >= ess_target."""
        if _ess_share(self.log_w + (1.0 - phi) * r) >= self.ess_target:
            return 1.0
        lo, hi = 0.0, 1.0 - phi
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if _ess_share(self.log_w + mid * r) >= self.ess_target:
                lo = mid
            else:
                hi = mid
        return phi + max(lo, 1e-12 * (1.0 - phi))

    def step(self, k: int) -> tuple[float, float, int, float]:
        """Advance from state k - 1 to k; returns (log incremental evidence, min ESS / N, stages, acceptance)."""
        lo = max(0, k - self.window + 1)
        self.G[:, k] = f = self._g(self.S[:, k - 1], k - 1)
        if self.z[k - 1] is None:  # likelihood 1: propagate, weights unchanged
            self.S[:, k] = f + self.q.draw(self.n, self.rng)
            self.L[:, k] = 0.0
            return 0.0, 1.0, 0, math.nan
        self.S[:, k], self.LQ[:, k] = self._propose(f, k)
        self.L[:, k] = self._loglik(self.S[:, k], k)
        log_inc, min_ess, phi, stages, rates = 0.0, 1.0, 0.0, 0, []
        while phi < 1.0:
            if stages == MAX_STAGES:
                raise EstimatorError(
                    f"reference: class {self.m}, step {k}: no end of tempering after {MAX_STAGES} stages"
                )
            with np.errstate(invalid="ignore"):  # the exact incremental weight; the moves change it
                r = self.q.log_pdf(self.S[:, k], self.G[:, k]) + self.L[:, k] - self.LQ[:, k]
            r = np.where(np.isnan(r), -np.inf, r)
            nxt = self._next_phi(phi, r)
            with np.errstate(invalid="ignore"):
                a = self.log_w + (nxt - phi) * r
            a = np.where(np.isnan(a), -np.inf, a)
            inc = _logsumexp(a)
            if not math.isfinite(inc):
                name = self.log.codebook.class_names[self.m]
                raise EstimatorError(f"reference: class {name!r}: every particle has weight 0 at step {k}")
            log_inc += inc
            self.log_w = a - inc
            ess = _ess_share(self.log_w)
            min_ess = min(min_ess, ess)
            phi, stages = nxt, stages + 1
            if phi < 1.0 or ess < 0.5:
                self._resample(lo, k)
                rates.append(self._move(k, phi))
        return log_inc, min_ess, stages, float(np.mean(rates)) if rates else math.nan

    def run(self) -> _ClassRun:
        K = self.log.K
        out = _ClassRun(np.zeros(K + 1), np.ones(K + 1), np.zeros(K + 1, dtype=int), np.full(K + 1, math.nan))
        out.ess[0] = self.initialise()
        for k in range(1, K + 1):
            inc, ess, stages, acc = self.step(k)
            out.log_evidence[k] = out.log_evidence[k - 1] + inc
            out.ess[k], out.stages[k], out.acceptance[k] = ess, stages, acc
        return out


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
    n = _check_int("particles", particles, 2)
    window = _check_int("window", window, 1)
    moves = _check_int("moves", moves, 0)
    ess_target = _check_float("ess_target", ess_target, 0.0, 1.0)
    if ess_target >= 1.0:
        raise InputError(f"ess_target: must be in (0, 1), got {ess_target!r}")
    defensive_share = _check_float("defensive_share", defensive_share, 0.0, 1.0, low_open=False)
    if defensive_share >= 1.0:
        raise InputError(f"defensive_share: must be in [0, 1), got {defensive_share!r}")
    defensive_scale = _check_float("defensive_scale", defensive_scale, 1.0, math.inf, low_open=False)
    iterations = _check_int("iterations", iterations, 1)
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
    runs = []
    class_lw = np.asarray(prior.class_log_weights, dtype=float)
    for m in range(M):
        if not np.isfinite(class_lw[m]):
            # no pose fits the class (the initialisation gave it no component, or weight 0): no sampler
            K1 = log.K + 1
            runs.append(_ClassRun(np.full(K1, -np.inf), np.zeros(K1), np.zeros(K1), np.zeros(K1)))
        else:
            sampler = _ClassSampler(log, prior, m, n, window, moves, ess_target, defensive_share, defensive_scale,
                                    iterations, rng)  # fmt: skip
            runs.append(sampler.run())
        if progress is not None:
            progress(m, M)
    log_ev = np.stack([r.log_evidence for r in runs], axis=1)
    lp = class_lw[None, :] + log_ev
    lp -= np.logaddexp.reduce(lp, axis=1, keepdims=True)
    return ReferencePosterior(
        log_posterior=lp,
        log_evidence=log_ev,
        ess=np.stack([r.ess for r in runs], axis=1),
        stages=np.stack([r.stages for r in runs], axis=1),
        acceptance=np.stack([r.acceptance for r in runs], axis=1),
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
