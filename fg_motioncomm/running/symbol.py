"""One symbol's decoder: views and moves in, the class posterior out (the core of ``fg_motioncomm.Receiver``).

A :class:`SymbolDecoder` holds what decoding one symbol needs -- the codebook, the camera, the
noise model, the decoder spec's estimator (Algorithm 1 or the iSAM2 graphs,
:func:`~fg_motioncomm.estimators.factory.make_estimator`) and, optionally, a policy (Sec. V) --
and is driven in the step order of Sec. II-B:

1. :meth:`SymbolDecoder.observe_stationary` once per waypoint of the stationary first execution
   (``n + 1`` views, each a pixel or ``None``); after the last one the belief is initialised as in
   Sec. IV (:func:`~fg_motioncomm.estimators.factory.start_belief` under the spec's start). One
   built with a ``prior`` skips this.
2. Per step: :meth:`SymbolDecoder.plan` gives the control ``u_k`` (any policy), the robot applies
   it, and :meth:`SymbolDecoder.step` takes ``u_k`` and the observation ``z_{k+1}`` seen after it.
3. At any time: :attr:`posterior`, :attr:`decision` and :attr:`estimate`.

The public receiver, :class:`~fg_motioncomm.running.receiver.Receiver`, drives one of these for a
single class and one per symbol for a message.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.base import Estimator
from fg_motioncomm.estimators.decoder import DEFAULT_DECODER, DecoderSpec
from fg_motioncomm.estimators.factory import make_estimator, start_belief
from fg_motioncomm.estimators.mixture import manage_mixture
from fg_motioncomm.formats.codebook import Codebook
from fg_motioncomm.formats.episode import EpisodeLog, check_hold
from fg_motioncomm.formats.jsonio import check_spd, finite_array
from fg_motioncomm.geometry import Array
from fg_motioncomm.metrics import Decision, above_threshold
from fg_motioncomm.models.camera import Camera
from fg_motioncomm.planners.base import PlanInfo, Policy
from fg_motioncomm.randomness import require_rng
from fg_motioncomm.scenario import paper_Q, paper_R

if TYPE_CHECKING:
    from fg_motioncomm.planners import DPWParams


#: Variance floor (rad^2, m^2) of a held step's receiver noise: a receiver that holds exactly
#: (``Q_hold`` ``None``) is predicted with 1 mrad and 1 mm standard deviations, which keeps the
#: iSAM2 motion factor's covariance invertible and changes nothing measurable.
HOLD_NOISE_FLOOR = 1e-6


def hold_noise(Q_hold: ArrayLike | None) -> Array:
    """The receiver's process noise (6, 6) over one step it holds (rad^2, m^2).

    ``Q_hold = (W, J)`` (``noise.Q_hold``): the hover's random walk per step ``W`` and its
    independent error at each capture ``J`` give a step-to-step pose change of variance
    ``W + 2 J``; ``None`` (holds exactly) gives 0. :data:`HOLD_NOISE_FLOOR` is added on the
    diagonal either way.
    """
    if Q_hold is None:
        return HOLD_NOISE_FLOOR * np.eye(6)
    walk, jitter = np.asarray(Q_hold, dtype=float)
    return walk + 2.0 * jitter + HOLD_NOISE_FLOOR * np.eye(6)


@dataclass(frozen=True)
class Estimate:
    """The receiver's estimate: the most probable component of the most probable class.

    Attributes
    ----------
    class_name : str
        The most probable class.
    component : int
        Index of the component in the belief.
    omega : ndarray, shape (3,)
        Receiver attitude, rotation vector of body w.r.t. the trajectory frame (rad).
    t : ndarray, shape (3,)
        Receiver position in the trajectory frame (m).
    pose_cov : ndarray, shape (6, 6)
        Covariance of ``(omega, t)`` in that order (rad^2, m^2), as in the state ``s``.
    sender : ndarray, shape (3,)
        Sender position in the trajectory frame (m).
    sender_cov : ndarray, shape (3, 3)
        Its covariance (m^2).
    k : int
        Steps taken.
    """

    class_name: str
    component: int
    omega: Array
    t: Array
    pose_cov: Array
    sender: Array
    sender_cov: Array
    k: int


def make_receiver_policy(
    name: str,
    codebook: Codebook,
    camera: Camera,
    Q: ArrayLike,
    R: ArrayLike,
    params: DPWParams | None = None,
    hold: ArrayLike | None = None,
    *,
    decoder: DecoderSpec | None = None,
) -> Policy:
    """The named policy, planning on a belief MDP over the batched EKF with this camera and noise.

    The planner always simulates beliefs with the EKF (Algorithm 2), whatever estimator decodes.
    ``hold`` (6, 6), the receiver's noise over a held step (:func:`hold_noise`): the searches
    (``"mcts"``, ``"greedy"``) may also choose to hold (:func:`~fg_motioncomm.planners.with_hold`;
    their :class:`PlanInfo` then says ``hold``); ``None`` (default): the paper's moves only.

    Raises
    ------
    InputError
        An unknown policy name.
    """
    from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
    from fg_motioncomm.planners import BeliefMDP, make_policy, with_hold

    spec = DEFAULT_DECODER if decoder is None else decoder
    ekf = MultiHypothesisEKF(
        np.asarray(codebook.waypoints), camera=camera, Q=Q, R=R, outlier_gate=spec.outlier_gate,
        innovation_dof=spec.innovation_dof,
    )  # fmt: skip
    if hold is None:
        mdp = BeliefMDP(ekf)
    else:
        table, row = with_hold()
        mdp = BeliefMDP(ekf, table, hold_action=row, hold_noise=np.asarray(hold, dtype=float))
    try:
        return make_policy(name, mdp, params=params)
    except ValueError as err:
        raise InputError(str(err)) from None


def planner_record(policy: Policy, hold_action: bool = False, hold: bool = False) -> dict[str, Any]:
    """The log's ``planner`` object: the policy's name, its search settings, and how it may hold.

    Parameters
    ----------
    policy : Policy
        Its ``name``, and its ``params`` (``DPWParams``) when it has them.
    hold_action : bool
        The search may choose to hold still at any step (message runs).
    hold : bool
        The receiver held still through the whole message.
    """
    d: dict[str, Any] = {"policy": str(policy.name)}
    params = getattr(policy, "params", None)
    if params is not None and dataclasses.is_dataclass(params):
        d.update(dataclasses.asdict(params))
    d["hold_action"] = bool(hold_action)
    if hold:
        d["hold"] = True
    return d


class SymbolDecoder:
    """An online decoder of one symbol: feed it views and moves, ask it what it believes.

    Parameters
    ----------
    codebook : Codebook
        The classes the sender may fly (hypothesis order of everything class-indexed).
    camera : Camera
        The receiver's ideal pinhole camera (intrinsics, image size, mount). Pixels given to
        :meth:`observe_stationary` and :meth:`step` are pixels of this camera: undistort them
        first (:func:`~fg_motioncomm.models.distortion.undistort_pixels`).
    rng : numpy.random.Generator or int
        The policy's random stream (a seed is turned into ``default_rng(seed)``): required, so
        that a seed reproduces a run bit for bit.
    decoder : DecoderSpec
        How it decodes, resolved (the :class:`~fg_motioncomm.running.receiver.Receiver` resolves
        names, files and the estimator override).
    Q : array-like, shape (9, 9), optional
        Process noise on ``s = (omega, t, x)`` (rad^2, m^2); the paper's by default.
    R : array-like, shape (2, 2), optional
        Observation noise (px^2); the paper's ``diag(10, 10)`` by default.
    policy : Policy or None
        Any object with ``plan(belief, rng) -> (u, PlanInfo)`` (the ``Receiver`` builds a named one,
        :func:`make_receiver_policy`), or ``None`` (then :meth:`plan` is refused).
    prior : GaussianMixtureBelief, optional
        Start from this belief (k = 0) instead of the stationary execution.
    Q_hold : array-like, shape (2, 6, 6), optional
        The receiver's pose drift per period while it holds during the stationary execution
        (rad^2, m^2), which the initialisation counts (``noise.Q_hold`` of ``fgmc-episode/1``);
        ``None`` (default): it holds exactly. Declare it for a hovering robot; shape (2, 6, 6), ``(walk, jitter)``.

    Raises
    ------
    InputError
        Noise of the wrong shape, no ``rng``.

    Examples
    --------
    >>> rx = SymbolDecoder(load_codebook("paper"), paper_camera(), rng=0, decoder=PRESETS["paper"])   # doctest: +SKIP
    >>> for z in views:                   # n + 1 pixels (or None) of the stationary execution
    ...     rx.observe_stationary(z)
    >>> u = rx.plan()                     # apply it, then:
    >>> rx.step(u, z_next)                # z_next may be None
    >>> rx.posterior, rx.decision, rx.estimate.t
    """

    def __init__(
        self,
        codebook: Codebook,
        camera: Camera,
        *,
        rng: np.random.Generator | int,
        decoder: DecoderSpec = DEFAULT_DECODER,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        policy: Policy | None = None,
        prior: GaussianMixtureBelief | None = None,
        Q_hold: ArrayLike | None = None,
    ) -> None:
        self.codebook = codebook
        self.camera = camera
        self.Q = paper_Q() if Q is None else finite_array(Q, "Q", (9, 9))
        self.R = paper_R() if R is None else finite_array(R, "R", (2, 2))
        check_spd(self.Q, "Q")
        check_spd(self.R, "R")
        self.Q_hold = None if Q_hold is None else check_hold(Q_hold, "Q_hold")
        self.decoder = decoder
        self.policy: Policy | None = policy
        self.rng = require_rng(rng)
        self._views: list[Array | None] = []
        self._controls: list[Array] = []
        self._any_hold = False  # a step was held: its log needs the message schedule that says so
        self._observations: list[Array | None] = []
        self._estimator: Estimator | None = None
        self._header: EpisodeLog | None = None
        self._prior: GaussianMixtureBelief | None = None
        self._held: tuple[int, int] | None = None  # (class, since step) of the decision
        self.last_plan: PlanInfo | None = None
        self.last_step_seconds = float("nan")
        if prior is not None:
            self._start(prior, None)

    # ------------------------------------------------------------------ feeding

    def observe_stationary(self, z: ArrayLike | None) -> GaussianMixtureBelief | None:
        """Take the view of the next waypoint of the stationary first execution.

        Parameters
        ----------
        z : array-like, shape (2,), or None
            The sender's pixel while it is at waypoint ``j`` (``j = 0, 1, ..., n`` in the order of
            the calls), ``None`` when it was not seen.

        Returns
        -------
        GaussianMixtureBelief or None
            The initial belief (Sec. IV) after the ``n + 1``-th view; ``None`` before.

        Raises
        ------
        InputError
            More than ``n + 1`` views, a pixel outside the image, or views the initialisation
            cannot start from (fewer than 4 seen).
        """
        if self._estimator is not None:
            raise InputError(
                f"z: the receiver is already initialised ({len(self._views)} stationary views"
                f"{' or a prior' if not self._views else ''}); give the steps to step()"
            )
        self._views.append(None if z is None else z)
        if len(self._views) < self.codebook.n + 1:
            return None
        header = EpisodeLog(
            codebook=self.codebook,
            camera=self.camera,
            Q=self.Q,
            R=self.R,
            Q_hold=self.Q_hold,
            prior=None,
            init_observations=tuple(self._views),
            controls=np.zeros((0, 6)),
            observations=(),
        )
        try:
            prior = start_belief(header, self.decoder.start)
        except InputError:
            self._views.pop()
            raise
        self._start(prior, header)
        return prior

    def _start(self, prior: GaussianMixtureBelief, header: EpisodeLog | None) -> None:
        self._header = header
        self._prior = prior
        self._estimator = make_estimator(self.decoder, self.codebook, self.camera, self.Q, self.R, prior)
        self._update_decision(prior)

    def plan(self) -> Array:
        """The control to apply next, from the policy on the current belief.

        Returns
        -------
        ndarray, shape (6,)
            ``u = (u_rot, u_trans)`` in body axes (rad, m). :attr:`last_plan` holds the policy's
            :class:`~fg_motioncomm.planners.base.PlanInfo`.

        Raises
        ------
        InputError
            Not initialised yet, or the receiver was built with ``policy=None``.
        """
        if self.policy is None:
            raise InputError("policy: this receiver was built with policy=None; choose the control yourself")
        u, info = self.policy.plan(self._require().belief, self.rng)
        self.last_plan = info
        return np.asarray(u, dtype=float)

    def step(self, u: ArrayLike, z: ArrayLike | None, hold: bool = False) -> GaussianMixtureBelief:
        """Apply control ``u``, then take the observation ``z`` seen after it (Sec. II-B).

        Parameters
        ----------
        u : array-like, shape (6,)
            The control applied, body axes (rad, m): ``t' = t + Exp(omega) u_trans``,
            ``Exp(omega') = Exp(omega) Exp(u_rot)``.
        z : array-like, shape (2,), or None
            The sender's pixel after the move (px), ``None`` when not seen.
        hold : bool
            The receiver held still for this step (``u`` must be zero), as in the stationary
            execution: the estimator predicts it with :func:`hold_noise` of ``Q_hold`` instead of
            ``Q``'s receiver block.

        Returns
        -------
        GaussianMixtureBelief
            The belief after the step. :attr:`last_step_seconds` is the estimator's time (s).

        Raises
        ------
        InputError
            Not initialised yet, ``u`` not 6 finite numbers, ``z`` not 2 finite numbers in the image.
        """
        est = self._require()
        u_arr = np.asarray(u, dtype=float)
        if u_arr.shape != (6,) or not np.all(np.isfinite(u_arr)):
            raise InputError(f"u: expected 6 finite numbers (u_rot rad, u_trans m), got {np.asarray(u).tolist()!r}")
        if z is not None:
            zz = np.asarray(z, dtype=float)
            if zz.shape != (2,) or not np.all(np.isfinite(zz)):
                raise InputError(f"z: expected None or 2 finite numbers (px), got {np.asarray(z).tolist()!r}")
            if not (0.0 <= zz[0] < self.camera.width and 0.0 <= zz[1] < self.camera.height):
                raise InputError(f"z: {zz.tolist()} is outside the {self.camera.width} x {self.camera.height} image")
        if hold and np.any(u_arr != 0.0):
            raise InputError(f"u: a held step has no control, got {u_arr.tolist()!r}")
        t0 = time.perf_counter()
        b = est.step(u, z, hold_noise(self.Q_hold)) if hold else est.step(u, z)
        mixture = self.decoder.mixture
        if mixture is not None:
            managed, origin = manage_mixture(b, np.asarray(self.codebook.waypoints), self.camera, self.R, mixture)
            if not np.array_equal(origin, np.arange(b.n_hypotheses)):
                est.replace_belief(managed, origin)
                b = managed
        self.last_step_seconds = time.perf_counter() - t0
        self._controls.append(u_arr)
        self._observations.append(z)
        self._any_hold |= bool(hold)
        self._update_decision(b)
        return b

    def _require(self) -> Estimator:
        if self._estimator is None:
            raise InputError(
                f"receiver: not initialised: {len(self._views)} of the {self.codebook.n + 1} stationary views given "
                "(observe_stationary) and no prior"
            )
        return self._estimator

    def _update_decision(self, b: GaussianMixtureBelief) -> None:
        """Carry the decision forward: the class held above the threshold and since which step.

        The same predicate as :func:`~fg_motioncomm.metrics.final_decision` on the whole history,
        kept in constant memory: a class is held at a step when it is the most probable and its
        probability exceeds the threshold.
        """
        w = b.weights
        m = int(np.argmax(w))
        if not above_threshold(w[m], self.threshold):
            self._held = None
        elif self._held is None or self._held[0] != m:
            self._held = (m, b.k)

    # ------------------------------------------------------------------ reading

    @property
    def threshold(self) -> float:
        """The decision threshold of :attr:`decision` (the spec's)."""
        return self.decoder.threshold

    @property
    def initialised(self) -> bool:
        """Whether the belief exists (all stationary views given, or a prior)."""
        return self._estimator is not None

    @property
    def belief(self) -> GaussianMixtureBelief:
        """The current belief (a Gaussian mixture whose components carry classes)."""
        return self._require().belief

    @property
    def k(self) -> int:
        """Steps taken since initialisation."""
        return len(self._controls)

    @property
    def class_names(self) -> tuple[str, ...]:
        """The codebook's classes: the order of :attr:`posterior`."""
        return tuple(self.codebook.class_names)

    @property
    def posterior(self) -> Array:
        """Class probabilities ``P(m)``, shape (M,), in :attr:`class_names` order."""
        return self.belief.weights

    @property
    def decision(self) -> Decision | None:
        """The decided class, its probability and the step since which it held; ``None``: undecided.

        Decided: the most probable class's probability is above :attr:`threshold` now, and the
        step is the first of the unbroken run of steps where it was (as ``fgmc replay`` reports).
        """
        if self._held is None:
            return None
        m, since = self._held
        return Decision(self.class_names[m], m, float(self.belief.weights[m]), since)

    @property
    def estimate(self) -> Estimate:
        """Pose and covariance of the most probable component of the most probable class."""
        b = self.belief
        i = b.map_component
        mean, cov = b.mean[i], b.cov[i]
        return Estimate(
            class_name=self.class_names[int(b.classes[i])],
            component=i,
            omega=mean[0:3].copy(),
            t=mean[3:6].copy(),
            pose_cov=cov[0:6, 0:6].copy(),
            sender=mean[6:9].copy(),
            sender_cov=cov[6:9, 6:9].copy(),
            k=b.k,
        )

    @property
    def restarts(self) -> tuple[tuple[int, int, str], ...]:
        """Graphs the estimator restarted after a numerical failure (iSAM2 only): (step, hypothesis, message)."""
        return tuple(getattr(self._estimator, "restarts", ()))

    @property
    def policy_name(self) -> str | None:
        """The policy's name, ``None`` without one."""
        return None if self.policy is None else self.policy.name

    @property
    def estimator(self) -> str:
        """The estimator's name (``"isam2"``, ``"ekf"``)."""
        return self._require().name

    @property
    def log(self) -> EpisodeLog:
        """What the receiver was given so far, as a ``fgmc-episode/1`` log (no truth).

        ``fgmc replay`` of it with the same estimator reproduces the beliefs. A receiver started
        from a prior records that prior (which must then have one component per class).

        Raises
        ------
        InputError
            Not initialised, started from a prior with several components per class, or a step
            was held (only a message log's ``schedule.hold`` records that).
        """
        self._require()
        if self._any_hold:
            raise InputError("log: a step was held; a held step is recorded only by a message log (schedule.hold)")
        h = self._header
        return EpisodeLog(
            codebook=self.codebook,
            camera=self.camera,
            Q=self.Q,
            R=self.R,
            Q_hold=self.Q_hold,
            prior=self._prior if h is None else None,
            init_observations=None if h is None else h.init_observations,
            controls=np.array(self._controls) if self._controls else np.zeros((0, 6)),
            observations=tuple(self._observations),
            decoder=self.decoder.to_dict(),
            planner=None if self.policy is None else planner_record(self.policy),
        )
