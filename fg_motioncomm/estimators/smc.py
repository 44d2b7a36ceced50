"""Sequential Monte Carlo over one class's states: the sampler of the particle reference and of the particle decoder.

One :class:`ClassSampler` per class targets ``p(s_0:k | z_1:k, m)`` under the package's model
(Sec. II: ``s_0`` from the class's start mixture, ``s_k+1 = g(s_k, u_k, m) + w_k``,
``p(z | s) = N(z; h(s), R)``, eq. 10) and estimates the class's evidence ``p(z_1:k | m)`` by the
product of its mean incremental weights. It is online: :meth:`ClassSampler.advance` takes one
``(u, z)`` step, so the same sampler serves :func:`~fg_motioncomm.estimators.reference.reference_posterior`
(a recorded log, step after step) and :class:`~fg_motioncomm.estimators.particle.ParticleWeighted`
(a running receiver). The devices (defensive start, linearised optimal proposal at each particle's
mode, adaptive tempering, split pCN moves of the newest states) are described in
:mod:`fg_motioncomm.estimators.reference`; each is corrected by an importance weight or a
Metropolis-Hastings acceptance, so the target stays exact.

With ``clutter_share = e > 0`` a detection in front of the camera has the likelihood
``(1 - e) N(z; h(s), R) + e / (W H)`` (a detector's false alarm, uniform over the image): the
model of a detector that is sometimes wrong, bounded below so that one bad detection cannot
remove a class. ``e = 0`` is eq. 10 exactly (the reference's target).
"""

from __future__ import annotations

import math
from contextlib import AbstractContextManager
from dataclasses import dataclass

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import EstimatorError, InputError
from fg_motioncomm.estimators._smc_kernels import linearised_proposal_kernel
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


_BLAS_CONTROLLER = None


def one_blas_thread() -> AbstractContextManager:
    """A context in which BLAS runs on one thread (``threadpoolctl``).

    The sampler's products are small ((N, 18) by (18, 18)); OpenBLAS's threads cost more than they
    save there, many times more on a busy machine, and numpy offers no way to say so per call.
    """
    global _BLAS_CONTROLLER
    from threadpoolctl import ThreadpoolController

    if _BLAS_CONTROLLER is None:
        _BLAS_CONTROLLER = ThreadpoolController()
    return _BLAS_CONTROLLER.limit(limits=1, user_api="blas")


def check_int(name: str, value: object, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise InputError(f"{name}: must be an integer >= {low}, got {value!r}")
    return int(value)


def check_float(name: str, value: object, low: float, high: float, *, low_open: bool = True) -> float:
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
    """:func:`linearised_proposal_numpy` compiled (``estimators._smc_kernels``): the same pieces, per particle."""
    f = np.ascontiguousarray(f, dtype=float)
    n = f.shape[0]
    ok = np.empty(n, dtype=np.bool_)
    G, gain = np.empty((n, 2, 9)), np.empty((n, 9, 2))
    S_inv, innov = np.empty((n, 2, 2)), np.empty((n, 2))
    linearised_proposal_kernel(
        f, np.ascontiguousarray(z, dtype=float), camera.K, camera.R_cb, camera.t_cb, float(camera.min_depth),
        np.ascontiguousarray(Q, dtype=float), np.ascontiguousarray(Rp, dtype=float), int(iterations),
        ok, G, gain, S_inv, innov,
    )  # fmt: skip
    return ok, G, gain, S_inv, innov


def linearised_proposal_numpy(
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



def pixel_log_likelihood_mixed(
    s: Array, z: Array, camera: Camera, pixel: GaussianDensity, clutter_share: float
) -> Array:
    """:func:`pixel_log_likelihood` with a share ``clutter_share`` of false alarms uniform over the image; (N,)."""
    ll = pixel_log_likelihood(s, z, camera, pixel)
    if clutter_share <= 0.0:
        return ll
    zh, depth = observe(s, camera)
    front = depth > camera.min_depth
    with np.errstate(divide="ignore"):
        mixed = np.logaddexp(
            math.log1p(-clutter_share) + ll, math.log(clutter_share / (camera.width * camera.height))
        )
    return np.where(front, mixed, ll)


@dataclass(frozen=True)
class StepStats:
    """What one :meth:`ClassSampler.advance` did.

    Attributes
    ----------
    log_increment : float
        ``log p(z_k | z_1:k-1, m)`` estimated (nats; 0 without observation).
    ess : float
        Smallest ESS / N over the step's tempering stages (1 without observation).
    stages : int
        Tempering stages (0 without observation).
    acceptance : float
        Mean Metropolis-Hastings acceptance rate of the step's moves (NaN where none ran).
    """

    log_increment: float
    ess: float
    stages: int
    acceptance: float


class ClassSampler:
    """The online SMC sampler of one class (module docstring; the method: :mod:`~fg_motioncomm.estimators.reference`).

    Parameters
    ----------
    prior : GaussianMixtureBelief
        The start; the components of class ``m`` are this class's ``s_0`` mixture.
    m : int
        The class.
    waypoints : ndarray, shape (M, n + 1, 3)
        The codebook's waypoints (m).
    camera : Camera
    Q, R : ndarray, shapes (9, 9) and (2, 2)
        Process noise on ``(omega, t, x)`` (rad^2, m^2) and pixel noise (px^2).
    particles, window, moves, ess_target, defensive_share, defensive_scale, iterations
        As :func:`~fg_motioncomm.estimators.reference.reference_posterior` takes them.
    rng : numpy.random.Generator
        Every draw of this sampler.
    clutter_share : float
        False-alarm share of a detection's likelihood, in [0, 1) (0: eq. 10).
    name : str
        The class's name, for errors.

    Notes
    -----
    ``S[:, c]`` is particle i's state ``s_j`` for column ``c = j - base``, ``G`` its transition
    mean ``g(s_j-1, u_j-1, m)``, ``L`` its ``log p(z_j | s_j)`` (0 without observation) and
    ``LQ`` the proposal's ``log q(s_j | s_j-1)`` of the newest state. Only the moved window and
    the fixed state before it are read, so older columns are dropped: memory stays bounded on
    a long message.
    """

    def __init__(self, prior: GaussianMixtureBelief, m: int, waypoints: Array, camera: Camera, Q: Array, R: Array, *,
                 particles: int = DEFAULT_PARTICLES, window: int = DEFAULT_WINDOW, moves: int = DEFAULT_MOVES,
                 ess_target: float = DEFAULT_ESS_TARGET, defensive_share: float = DEFAULT_DEFENSIVE_SHARE,
                 defensive_scale: float = DEFAULT_DEFENSIVE_SCALE, iterations: int = DEFAULT_ITERATIONS,
                 rng: np.random.Generator, clutter_share: float = 0.0, name: str = "") -> None:  # fmt: skip
        n = particles
        self.m, self.n, self.rng, self.name = m, n, rng, name or str(m)
        self.iterations = iterations
        self.window, self.moves, self.ess_target = window, moves, ess_target
        self.clutter_share = float(clutter_share)
        self.camera = camera
        self.q0 = GaussianDensity(np.asarray(Q, dtype=float))
        self.pixel = GaussianDensity(np.asarray(R, dtype=float))
        self.pixel_p = GaussianDensity(PROPOSAL_R_INFLATION * np.asarray(R, dtype=float))
        self.waypoints = np.asarray(waypoints, dtype=float)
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
        self.k0 = prior.k  # the belief's step at the start: the sender's schedule continues from it
        #: per transition out of state j (key j): control, sender displacement, and the noise
        #: density into state j + 1; per state j + 1 (key j) its observation or None. Only the
        #: keys the window reads are kept.
        self.u: dict[int, Array] = {}
        self.disp: dict[int, Array] = {}
        self.qs: dict[int, GaussianDensity] = {}
        self.z: dict[int, Array | None] = {}
        self.base = 0  # state index of column 0
        self._cap = max(2 * (window + 2), 16)
        self.S = np.zeros((n, self._cap, 9))
        self.G = np.zeros((n, self._cap, 9))
        self.L = np.zeros((n, self._cap))
        self.LQ = np.zeros((n, self._cap))
        self.beta = 0.5  # pCN step, adapted towards TARGET_ACCEPTANCE
        self.ancestors = np.arange(n)  # of the last resampling: the two halves of the moves
        self.log_evidence = 0.0
        self.j = 0  # states after s_0
        self.initial_ess = self._initialise()

    # -- bookkeeping ----------------------------------------------------------------------------
    def _c(self, j: int) -> int:
        """Column of state ``j``."""
        return j - self.base

    def _make_room(self) -> None:
        """Before state ``j + 1`` is written: keep the columns the window will read, drop the rest."""
        if self._c(self.j + 1) < self._cap:
            return
        keep = self.window + 1
        first = self.j + 1 - keep  # oldest state the next window reads (the state before it)
        c0 = self._c(first)
        for a in (self.S, self.G, self.L, self.LQ):
            a[:, :keep] = a[:, c0 : c0 + keep]
        self.base = first

    def _q(self, j: int) -> GaussianDensity:
        """The noise density of the transition into state ``j >= 1``."""
        return self.qs[j - 1]

    # -- densities of the path posterior ------------------------------------------------------
    def _g(self, s: Array, j: int) -> Array:
        """``g(s_j, u_j, m)``: the transition mean of ``s_j+1``, shape (N, 9)."""
        return transition(s, self.u[j], self.disp[j])

    def _loglik(self, s: Array, j: int) -> Array:
        """``log p(z_j | s_j)`` (N,)."""
        z = self.z[j - 1] if j >= 1 else None
        if z is None:
            return np.zeros(s.shape[0])
        return pixel_log_likelihood_mixed(s, z, self.camera, self.pixel, self.clutter_share)

    # -- the algorithm --------------------------------------------------------------------------
    def _initialise(self) -> float:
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
        a, b = self._c(max(lo - 1, 0)), self._c(k) + 1
        self.S[:, a:b] = self.S[idx, a:b]
        self.G[:, a:b] = self.G[idx, a:b]
        self.L[:, a:b] = self.L[idx, a:b]
        self.LQ[:, b - 1] = self.LQ[idx, b - 1]
        self.log_w = np.full(self.n, -math.log(self.n))

    def _linearise(self, f: Array, k: int) -> tuple[Array, Array, Array, Array, Array]:
        """:func:`linearised_proposal` at the predictions ``f`` (N, 9) for ``z_k``."""
        return linearised_proposal(f, self.z[k - 1], self.camera, self._q(k).cov, self.pixel_p.cov, self.iterations)

    def _proposal_log_pdf(self, s: Array, f: Array, k: int) -> Array:
        """``log q(s_k | s_k-1)`` (N,) of states ``s`` (N, 9) for predictions ``f = g(s_k-1)`` (N, 9)."""
        ok, G, gain, S_inv, innov = self._linearise(f, k)
        return self._mixture_log_pdf(s, f, k, ok, G, gain, S_inv, innov)

    def _mixture_log_pdf(self, s: Array, f: Array, k: int, ok: Array, G: Array, gain: Array, S_inv: Array,
                         innov: Array) -> Array:  # fmt: skip
        # N(s; mu, Sigma) with mu = f + gain innov, Sigma^-1 = Q^-1 + G^T Rp^-1 G and
        # log det Sigma = log det Q + log det Rp - log det S: the Q part and the Rp part
        q = self._q(k)
        log_trans = q.log_pdf(s, f)
        dm = s - f - np.einsum("nij,nj->ni", gain, innov)
        Gd = np.einsum("nij,nj->ni", G, dm)
        logdet_s_inv = np.log(S_inv[:, 0, 0] * S_inv[:, 1, 1] - S_inv[:, 0, 1] * S_inv[:, 1, 0])
        log_lin = q.log_pdf(dm, 0.0) + self.pixel_p.log_pdf(Gd, 0.0) + LOG_2PI - 0.5 * logdet_s_inv
        mixture = np.logaddexp(math.log1p(-PROPOSAL_TRANSITION_SHARE) + log_lin,
                               math.log(PROPOSAL_TRANSITION_SHARE) + log_trans)  # fmt: skip
        return np.where(ok, mixture, log_trans)

    def _propose(self, f: Array, k: int) -> tuple[Array, Array]:
        """Draw ``s_k`` around the predictions ``f`` (N, 9); returns it and ``log q(s_k | s_k-1)`` (N,)."""
        n, rng = self.n, self.rng
        ok, G, gain, S_inv, innov = self._linearise(f, k)
        w = self._q(k).draw(n, rng)
        v = self.pixel_p.draw(n, rng)
        # Matheron's rule: f + w + gain (innov - G w - v) is a draw of N(mu, Sigma)
        s_lin = f + w + np.einsum("nij,nj->ni", gain, innov - np.einsum("nij,nj->ni", G, w) - v)
        from_transition = (rng.random(n) < PROPOSAL_TRANSITION_SHARE) | ~ok
        s_new = np.where(from_transition[:, None], f + w, s_lin)
        return s_new, self._mixture_log_pdf(s_new, f, k, ok, G, gain, S_inv, innov)

    def _log_target(self, X: Array, Gx: Array, Lx: Array, Qx: Array, lo: int, phi: float) -> Array:
        """Log of the bridge density's factors that involve the window ``lo..k`` (N,).

        ``X``, ``Gx`` (N, J, 9) are the window's states and transition means (``Gx[:, 0]``
        ``= g(s_lo-1)``, unused when ``lo = 0``), ``Lx`` (N, J) their log-likelihoods and ``Qx``
        (N,) the proposal's log-density of the newest state (read only when ``phi < 1``). The
        newest state enters as ``q^(1 - phi) (N(s_k; g, Q) p(z_k | s_k))^phi``.
        """
        left = self.prior.log_pdf(X[:, 0]) if lo == 0 else self._q(lo).log_pdf(X[:, 0], Gx[:, 0])
        trans = [self._q(lo + i).log_pdf(X[:, i], Gx[:, i]) for i in range(1, X.shape[1])]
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
        a, b = self._c(lo), self._c(k) + 1
        ids = np.flatnonzero(move)
        n = ids.size
        X = self.S[ids, a:b]
        anchors = (self.G[ids, a], self.G[fit, a]) if lo > 0 else (None, None)
        prop, log_correction = pcn_proposal(
            X.reshape(n, 9 * J), self.S[fit, a:b].reshape(-1, 9 * J), self.beta, self.rng, *anchors
        )
        P = prop.reshape(n, J, 9)
        GP = np.empty_like(P)
        GP[:, 0] = self.G[ids, a]
        for i in range(1, J):
            GP[:, i] = self._g(P[:, i - 1], lo + i - 1)
        LP = np.zeros((n, J))
        for i in range(J):
            j = lo + i
            if j >= 1 and self.z[j - 1] is not None:
                LP[:, i] = self._loglik(P[:, i], j)
        QP = self._proposal_log_pdf(P[:, -1], GP[:, -1], k) if phi < 1.0 else self.LQ[ids, b - 1]
        with np.errstate(invalid="ignore"):
            log_ratio = (
                self._log_target(P, GP, LP, QP, lo, phi)
                - self._log_target(X, self.G[ids, a:b], self.L[ids, a:b], self.LQ[ids, b - 1], lo, phi)
                + log_correction
            )
        log_ratio = np.where(np.isnan(log_ratio), -np.inf, log_ratio)
        accept = np.log(self.rng.random(n)) < log_ratio
        acc = ids[accept]
        self.S[acc, a:b] = P[accept]
        self.G[acc, a + 1 : b] = GP[accept, 1:]
        self.L[acc, a:b] = LP[accept]
        self.LQ[acc, b - 1] = QP[accept]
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

    def advance(self, u: Array, z: Array | None, Q: Array | None = None) -> StepStats:
        """Apply ``u`` (6,), then take ``z`` (2,) or ``None``: state ``k = j + 1``.

        ``Q`` (9, 9), when given, is this step's process noise in place of the sampler's (a held
        step). :attr:`log_evidence` grows by the returned ``log_increment``.

        Raises
        ------
        EstimatorError
            Every particle lost its weight (``z`` impossible under the class to the sampler's
            resolution), or the tempering did not end.
        """
        self._make_room()
        k = self.j + 1
        self.u[self.j] = np.asarray(u, dtype=float)
        self.disp[self.j] = sender_displacement(self.waypoints, self.k0 + self.j)[self.m]
        self.qs[self.j] = self.q0 if Q is None else GaussianDensity(np.asarray(Q, dtype=float))
        self.z[self.j] = None if z is None else np.asarray(z, dtype=float)
        old = k - self.window - 2  # the window of step k reads keys k - window .. k - 1
        for store in (self.u, self.disp, self.qs, self.z):
            store.pop(old, None)
        self.j = k
        ck, cp = self._c(k), self._c(k - 1)
        lo = max(0, k - self.window + 1)
        self.G[:, ck] = f = self._g(self.S[:, cp], k - 1)
        if z is None:  # likelihood 1: propagate, weights unchanged
            self.S[:, ck] = f + self._q(k).draw(self.n, self.rng)
            self.L[:, ck] = 0.0
            return StepStats(0.0, 1.0, 0, math.nan)
        self.S[:, ck], self.LQ[:, ck] = self._propose(f, k)
        self.L[:, ck] = self._loglik(self.S[:, ck], k)
        log_inc, min_ess, phi, stages, rates = 0.0, 1.0, 0.0, 0, []
        q = self._q(k)
        while phi < 1.0:
            if stages == MAX_STAGES:
                raise EstimatorError(
                    f"particles: class {self.name!r}, step {k}: no end of tempering after {MAX_STAGES} stages"
                )
            ck = self._c(k)
            with np.errstate(invalid="ignore"):  # the exact incremental weight; the moves change it
                r = q.log_pdf(self.S[:, ck], self.G[:, ck]) + self.L[:, ck] - self.LQ[:, ck]
            r = np.where(np.isnan(r), -np.inf, r)
            nxt = self._next_phi(phi, r)
            with np.errstate(invalid="ignore"):
                a = self.log_w + (nxt - phi) * r
            a = np.where(np.isnan(a), -np.inf, a)
            inc = _logsumexp(a)
            if not math.isfinite(inc):
                raise EstimatorError(f"particles: class {self.name!r}: every particle has weight 0 at step {k}")
            log_inc += inc
            self.log_w = a - inc
            ess = _ess_share(self.log_w)
            min_ess = min(min_ess, ess)
            phi, stages = nxt, stages + 1
            if phi < 1.0 or ess < 0.5:
                self._resample(lo, k)
                rates.append(self._move(k, phi))
        self.log_evidence += log_inc
        return StepStats(log_inc, min_ess, stages, float(np.mean(rates)) if rates else math.nan)

    def particle_states(self) -> tuple[Array, Array]:
        """The particles' newest states ``s_k``, shape (N, 9), and their normalised log-weights, shape (N,)."""
        return self.S[:, self._c(self.j)].copy(), self.log_w.copy()
