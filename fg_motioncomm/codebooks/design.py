"""Codebook design and analysis for messages (``fgmc codebook design`` / ``analyze``, ``docs/messages.md``).

**The evidence of a symbol.** For a receiver standing still at pose ``r`` with the pose
uncertainty ``P0`` the initialisation leaves, the batched EKF (Algorithm 1) is run on the
noise-free views of class ``a`` flown once (``n`` steps, with the process noise ``Q`` in the
predictions, so the receiver's own motion noise counts); every hypothesis starts from the same
belief ``N((r, w[0]), P0)``, as after a symbol boundary. ``E[a, b]``, the log-likelihood of
hypothesis ``a`` minus that of ``b``, is the expected evidence (nats) one execution gives for the
class sent over class ``b`` (the Kullback-Leibler divergence of the two predictive sequences at
their mean).

**The design criterion** is the union bound on the symbol error,
``U = mean_{r, a} sum_{b != a} exp(-E_r[a, b])``, averaged over the start region's bearings
(-30, 0, +30 deg at 4.2 m, facing the centroid): ``exp(-E)`` bounds the chance that a
likelihood-ratio test prefers ``b`` over ``a``, and the sum over ``b`` bounds the chance of
preferring any wrong class. Minimising it makes the worst pairs as distinguishable as possible
while still rewarding the others. The waypoints are optimised in the vertical plane ``x = 0``
facing the start (the physics world's sender flies one vertical plane), inside a square of side
``extent`` centred on the shared first waypoint ``(0, 0, 0)``, consecutive waypoints at least
``0.15 extent`` apart, by a seeded stochastic hill climb (one waypoint moved at a time, the step
shrinking geometrically). The result is judged by simulation (``fgmc experiment``), not by ``U``.

**The analysis** maps ``E`` over a grid of viewpoints: the expected steps to a 0.95 decision
proxy, the step at which the evidence against the closest class reaches
``l* = ln(0.95 / 0.05) + ln(M - 1)`` (the evidence a decision needs; beyond one execution,
extrapolated at its mean rate), the median over the sent classes (:func:`steps_proxy`), and the
pairwise confusion proxy ``softmax_b(-E[a, b])`` at the nominal start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.codebooks.check import check_codebook
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.codebook import Codebook
from fg_motioncomm.geometry import Array, so3_exp, so3_log
from fg_motioncomm.models import Camera, observe, paper_camera
from fg_motioncomm.scenario import START_BEARING_MAX_DEG, START_DISTANCE, paper_Q, paper_R

#: Bearings (deg) of the start region the design criterion averages over.
DESIGN_BEARINGS_DEG = (-START_BEARING_MAX_DEG, 0.0, START_BEARING_MAX_DEG)
#: Closest two consecutive waypoints may be, as a share of the extent.
MIN_SEGMENT_SHARE = 0.15
#: Decision threshold of the steps proxy.
PROXY_THRESHOLD = 0.95


def viewpoint(centroid: ArrayLike, distance: float, bearing_deg: float) -> Array:
    """Receiver pose ``(omega, t)`` (6,), ``distance`` m from ``centroid`` at ``bearing_deg`` from -x, facing it."""
    c = np.asarray(centroid, dtype=float)
    b = math.radians(bearing_deg)
    t = c + np.array([-distance * math.cos(b), -distance * math.sin(b), 0.0])
    return np.concatenate([[0.0, 0.0, b], t])


def init_pose_cov(
    waypoints: ArrayLike,
    r0: ArrayLike,
    camera: Camera | None = None,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
) -> Array:
    """The covariance (9, 9) the initialisation (Sec. IV) leaves at pose ``r0``, averaged over the classes sent.

    Each class is flown once, seen without noise from ``r0``; its own component's covariance in
    the initial belief is taken.
    """
    from fg_motioncomm.estimators.init import initialise_belief

    W = np.asarray(waypoints, dtype=float)
    camera = paper_camera() if camera is None else camera
    Q = paper_Q() if Q is None else np.asarray(Q, dtype=float)
    R = paper_R() if R is None else np.asarray(R, dtype=float)
    covs = []
    for a in range(W.shape[0]):
        views = []
        for j in range(W.shape[1]):
            z, depth = observe(np.concatenate([r0, W[a, j]]), camera)
            views.append(z if camera.inside(z, depth) else None)
        try:
            b = initialise_belief(W, views, camera, R, Q)
        except InputError:
            continue
        covs.append(b.cov[b.components_of(a)[0]])
    if not covs:
        raise InputError("codebook: the initialisation cannot start from any class at the start")
    P = np.mean(covs, axis=0)
    return 0.5 * (P + P.T)


def symbol_evidence(
    waypoints: ArrayLike,
    r0: ArrayLike,
    P0: ArrayLike,
    camera: Camera | None = None,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
    per_step: bool = False,
) -> Array:
    """``E[a, b]`` (M, M), nats: the evidence one execution of class ``a`` gives over ``b`` (module docstring).

    With ``per_step``, the evidence after each of the execution's steps, shape (n, M, M).

    Parameters
    ----------
    waypoints : array-like, shape (M, n + 1, 3)
    r0 : array-like, shape (6,)
        The receiver's pose (it stands still).
    P0 : array-like, shape (9, 9)
        The covariance every hypothesis starts with.
    camera, Q, R
        Default: the paper's.
    """
    from fg_motioncomm.estimators.ekf import MultiHypothesisEKF

    W = np.asarray(waypoints, dtype=float)
    M, n = W.shape[0], W.shape[1] - 1
    camera = paper_camera() if camera is None else camera
    Q = paper_Q() if Q is None else np.asarray(Q, dtype=float)
    R = paper_R() if R is None else np.asarray(R, dtype=float)
    ekf = MultiHypothesisEKF(W, camera=camera, Q=Q, R=R)
    r0 = np.asarray(r0, dtype=float)
    mean = np.tile(np.concatenate([r0, W[0, 0]]), (M, 1))
    cov = np.tile(np.asarray(P0, dtype=float), (M, 1, 1))
    u = np.zeros(6)
    E = np.zeros((n, M, M))
    for a in range(M):
        b = GaussianMixtureBelief(mean, cov, np.full(M, -math.log(M)), 0)
        for k in range(n):
            z, depth = observe(np.concatenate([r0, W[a, k + 1]]), camera)
            b = ekf.step(b, u, z if camera.inside(z, depth) else None)
            E[k, a] = b.log_weights[a] - b.log_weights
    return E if per_step else E[-1]


def union_bound(E: ArrayLike) -> float:
    """``mean_a sum_{b != a} exp(-E[a, b])`` for ``E`` (M, M) or a stack (B, M, M) (averaged over B too)."""
    E = np.asarray(E, dtype=float)
    E = E.reshape((-1,) + E.shape[-2:])
    M = E.shape[-1]
    off = ~np.eye(M, dtype=bool)
    return float(np.mean(np.sum(np.where(off, np.exp(-np.minimum(E, 700.0)), 0.0), axis=-1)))


def _flyable(w: Array, extent: float) -> bool:
    """Consecutive waypoints (and the return ``w[n] -> w[0]``) at least ``MIN_SEGMENT_SHARE * extent`` apart."""
    d = np.linalg.norm(np.diff(np.vstack([w, w[:1]]), axis=0), axis=1)
    return bool(np.all(d >= MIN_SEGMENT_SHARE * extent))


@dataclass(frozen=True)
class DesignResult:
    """A designed codebook and its criterion.

    Attributes
    ----------
    codebook : Codebook
    union_bound : float
        ``U`` of the design (module docstring), lower is better.
    min_evidence : float
        ``min`` over bearings and pairs of ``E[a, b]`` (nats).
    iterations : int
        Hill-climb proposals tried.
    """

    codebook: Codebook
    union_bound: float
    min_evidence: float
    iterations: int


def design_codebook(
    n_classes: int,
    n_waypoints: int,
    *,
    extent: float = 1.6,
    seed: int = 0,
    iterations: int = 400,
    name: str | None = None,
    camera: Camera | None = None,
) -> DesignResult:
    """Design a ``fgmc-codebook/1`` codebook for messages (criterion: module docstring).

    Parameters
    ----------
    n_classes : int
        ``C >= 2``.
    n_waypoints : int
        ``n + 1 >= 4`` waypoints per class (the first shared).
    extent : float
        Side of the square (m) the waypoints stay in, in the plane ``x = 0``; 1.6 m is the paper
        codebook's.
    seed : int
        Seeds the hill climb (``numpy.random.default_rng(seed)``): the same seed, the same codebook.
    iterations : int
        Waypoint moves proposed.
    name : str, optional
        The codebook's name (default ``designed-C<C>-N<N>``).
    camera : Camera, optional

    Raises
    ------
    InputError
        ``classes`` < 2, ``waypoints`` < 4, ``extent`` not positive, ``iterations`` < 0.
    """
    C, N = int(n_classes), int(n_waypoints)
    if C < 2:
        raise InputError(f"classes: must be at least 2, got {n_classes}")
    if N < 4:
        raise InputError(f"waypoints: must be at least 4 (the initialisation needs them), got {n_waypoints}")
    if not (math.isfinite(extent) and 0.1 <= extent <= 4.0):
        raise InputError(f"extent: must be between 0.1 and 4 m (seen whole from 4.2 m), got {extent}")
    if iterations < 0:
        raise InputError(f"iterations: must be at least 0, got {iterations}")
    rng = np.random.default_rng(seed)
    camera = paper_camera() if camera is None else camera
    half = extent / 2.0
    names = tuple(f"s{i}" for i in range(C))
    W = np.zeros((C, N, 3))
    for c in range(C):
        while True:
            W[c, 1:, 1:] = rng.uniform(-half, half, size=(N - 1, 2))
            if _flyable(W[c], extent):
                break
    starts = [viewpoint(W.reshape(-1, 3).mean(axis=0), START_DISTANCE, b) for b in DESIGN_BEARINGS_DEG]
    covs = [init_pose_cov(W, r, camera) for r in starts]

    def score(Wc: Array) -> tuple[float, float]:
        E = np.stack([symbol_evidence(Wc, r, P, camera) for r, P in zip(starts, covs, strict=True)])
        off = ~np.eye(C, dtype=bool)
        return union_bound(E), float(np.min(E[:, off]))

    best, best_min = score(W)
    for it in range(int(iterations)):
        step = extent * 0.3 * (0.1 ** (it / max(1, iterations)))
        c, j = int(rng.integers(C)), int(rng.integers(1, N))
        trial = W.copy()
        trial[c, j, 1:] = np.clip(trial[c, j, 1:] + rng.normal(0.0, step, size=2), -half, half)
        if not _flyable(trial[c], extent):
            continue
        u, mn = score(trial)
        if u < best:
            W, best, best_min = trial, u, mn
    cb = Codebook(name or f"designed-C{C}-N{N}", names, W, "m")
    check_codebook(cb, camera)
    return DesignResult(cb, best, best_min, int(iterations))


@dataclass(frozen=True)
class AmbiguityMap:
    """Where a codebook is hard to decode from (``fgmc codebook analyze``).

    Attributes
    ----------
    xs, ys : ndarray, shape (X,), (Y,)
        Receiver positions of the grid in the trajectory frame (m), at the centroid's height,
        each facing the centroid.
    steps : ndarray, shape (Y, X)
        Expected steps to a 0.95 decision (proxy, module docstring), median over the classes sent;
        ``inf`` where a pair gets no evidence.
    evidence : ndarray, shape (M, M)
        ``E[a, b]`` at the nominal start (nats per execution).
    confusion : ndarray, shape (M, M)
        ``softmax_b(-E[a, b])`` at the nominal start (rows sum to 1).
    nominal_steps : float
        The proxy at the nominal start.
    """

    xs: Array
    ys: Array
    steps: Array
    evidence: Array
    confusion: Array
    nominal_steps: float


def steps_proxy(E_steps: ArrayLike, threshold: float = PROXY_THRESHOLD) -> float:
    """Expected steps to a ``threshold`` decision from the per-step evidence ``E_steps`` (n, M, M).

    For each class sent, the first step (fractional, linear between steps, extrapolated at the
    execution's mean rate beyond it) at which the evidence against its closest class reaches
    ``l* = ln(threshold / (1 - threshold)) + ln(M - 1)``; the median over the classes.
    """
    E = np.asarray(E_steps, dtype=float)
    n, M = E.shape[0], E.shape[1]
    need = math.log(threshold / (1.0 - threshold)) + math.log(max(M - 1, 1))
    worst = np.where(np.eye(M, dtype=bool)[None], np.inf, E).min(axis=2)  # (n, M)
    out = []
    for a in range(M):
        curve = np.concatenate([[0.0], worst[:, a]])
        hit = np.flatnonzero(curve >= need)
        if hit.size:
            k = int(hit[0])
            out.append(k - 1 + (need - curve[k - 1]) / (curve[k] - curve[k - 1]))
        elif curve[-1] > 0:
            out.append(n * need / curve[-1])
        else:
            out.append(math.inf)
    return float(np.median(out))


def analyze_codebook(
    codebook: Codebook, *, grid: int = 9, half_width: float = 4.0, camera: Camera | None = None
) -> AmbiguityMap:
    """The ambiguity map of a codebook over a ``grid x grid`` square of viewpoints (module docstring).

    The grid spans ``x`` from 1.5 to ``1.5 + 2 half_width`` m in front of the centroid (along -x)
    and ``y`` within ``+- half_width`` m; every viewpoint faces the centroid and starts with the
    covariance the initialisation leaves there (:func:`init_pose_cov`); where it cannot start,
    the map is ``inf``.
    """
    if grid < 2:
        raise InputError(f"grid: must be at least 2, got {grid}")
    camera = paper_camera() if camera is None else camera
    W = np.asarray(codebook.waypoints, dtype=float)
    c = W.reshape(-1, 3).mean(axis=0)
    nominal = viewpoint(c, START_DISTANCE, 0.0)
    P0 = init_pose_cov(W, nominal, camera)
    xs = c[0] - np.linspace(1.5, 1.5 + 2 * half_width, grid)
    ys = c[1] + np.linspace(-half_width, half_width, grid)
    steps = np.empty((grid, grid))
    for iy, y in enumerate(ys):
        for ix, x in enumerate(xs):
            d = np.array([x, y, c[2]]) - c
            yaw = math.atan2(-d[1], -d[0])
            r = np.concatenate([so3_log(so3_exp([0.0, 0.0, yaw])), [x, y, c[2]]])
            try:
                P = init_pose_cov(W, r, camera)
            except InputError:  # the initialisation cannot start from here (the sender not seen)
                steps[iy, ix] = np.inf
                continue
            steps[iy, ix] = steps_proxy(symbol_evidence(W, r, P, camera, per_step=True))
    E_steps = symbol_evidence(W, nominal, P0, camera, per_step=True)
    E = E_steps[-1]
    logits = -np.where(np.eye(W.shape[0], dtype=bool), 0.0, E)
    conf = np.exp(logits - logits.max(axis=1, keepdims=True))
    conf /= conf.sum(axis=1, keepdims=True)
    return AmbiguityMap(xs, ys, steps, E, conf, steps_proxy(E_steps))
