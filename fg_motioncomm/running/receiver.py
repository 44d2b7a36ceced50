"""The online receiver, one object a robot feeds with its views and moves (``fg_motioncomm.Receiver``).

A :class:`Receiver` decodes a single class (the paper's episode) or a message, a stream of
symbols (``symbols``, ``executions_per_symbol``: ``docs/messages.md``), with the decoder spec it
is given, and is driven in the step order of Sec. II-B:

1. :meth:`Receiver.observe_stationary` once per waypoint of the stationary first execution
   (``n + 1`` views, each a pixel or ``None``); after the last one the belief is initialised as in
   Sec. IV. A receiver built with a ``prior`` skips this.
2. Per step: :meth:`Receiver.plan` gives the control ``u_k`` (any policy), the robot applies it, and
   :meth:`Receiver.step` takes ``u_k`` and the observation ``z_{k+1}`` seen after it (or ``None``).
3. At any time: :attr:`Receiver.posterior` (class probabilities of the current symbol),
   :attr:`Receiver.decision` (decided class, probability and step, or ``None``),
   :attr:`Receiver.estimate` (pose and covariance of the most probable component) and, for a
   message, :attr:`Receiver.symbols` (what every closed symbol was decoded to).

Each symbol is decoded by a :class:`~fg_motioncomm.running.symbol.SymbolDecoder`; at a symbol
boundary the next one starts from the finished one's belief
(:mod:`~fg_motioncomm.running.boundary`). ``fgmc run``, ``send``, ``demo`` and ``experiment``
(:func:`~fg_motioncomm.running.closed_loop.fly`) and ``fgmc replay`` drive a :class:`Receiver`,
so a robot running one decodes exactly as they do. The receiver knows nothing of ROS or of any
world: ``docs/real-robot.md`` shows a ROS 2 node calling it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.decoder import DecoderSpec, resolve_decoder
from fg_motioncomm.formats.codebook import Codebook
from fg_motioncomm.formats.episode import EpisodeLog
from fg_motioncomm.formats.jsonio import short_repr
from fg_motioncomm.geometry import Array
from fg_motioncomm.metrics import Decision, above_threshold
from fg_motioncomm.models.camera import Camera
from fg_motioncomm.planners.base import PlanInfo, Policy
from fg_motioncomm.randomness import require_rng
from fg_motioncomm.running.boundary import (
    LOOKBACK_SPREAD,
    SymbolDecoding,
    lookback_prior,
    next_symbol_prior,
)
from fg_motioncomm.running.symbol import Estimate, SymbolDecoder, hold_noise, make_receiver_policy
from fg_motioncomm.scenario import MESSAGE_HOLD_ACTION

if TYPE_CHECKING:
    from fg_motioncomm.planners import DPWParams


#: The policies that search the belief MDP and so may choose the hold action.
SEARCHES = ("mcts", "greedy")


def default_hold_action(hold: bool, policies: Sequence[object]) -> bool:
    """Whether a message's planner may choose to hold when it is not told.

    Parameters
    ----------
    hold : bool
        The receiver holds throughout (the planner's ``hold``): then there is nothing to choose.
    policies : sequence of str or Policy
        The run's policies, by name or as objects.

    Returns
    -------
    bool
        :data:`~fg_motioncomm.scenario.MESSAGE_HOLD_ACTION` without ``hold`` when a search is
        among ``policies`` by name (:data:`SEARCHES`); ``False`` for policy objects alone (their
        own action set decides) and for random and stay alone.
    """
    return MESSAGE_HOLD_ACTION and not hold and any(isinstance(p, str) and p in SEARCHES for p in policies)


def check_executions_per_symbol(executions: int) -> int:
    """``executions`` (per symbol) if it is a positive integer, else ``InputError`` (``executions_per_symbol: ...``)."""
    if isinstance(executions, bool) or not isinstance(executions, int | np.integer) or executions < 1:
        raise InputError(f"executions_per_symbol: must be a positive integer, got {short_repr(executions)}")
    return int(executions)


class Receiver:
    """An online decoder of one class or of a message: feed it views and moves, ask it what it believes.

    One :class:`~fg_motioncomm.running.symbol.SymbolDecoder` decodes a single class for as many
    steps as it is given; a message (``symbols`` or ``executions_per_symbol`` given) is decoded
    symbol by symbol, each ``R n`` steps long, the pose carried across every boundary
    (:mod:`~fg_motioncomm.running.boundary`).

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
        that a seed reproduces a run bit for bit; one stream serves every symbol.
    decoder : DecoderSpec or str, optional
        How it decodes: a spec, a preset name (``"default"``, ``"paper"``, ``"ekf-twin"``) or a
        ``fgmc-decoder/1`` file (default the ``default`` preset). Its ``threshold`` is the
        decision threshold (per symbol in a message), ``message.max_modes`` the most pose modes
        carried across a boundary (:func:`~fg_motioncomm.running.boundary.next_symbol_prior`),
        and ``message.lookback`` whether an erased symbol stays open to the evidence of the
        symbols after it (:func:`~fg_motioncomm.running.boundary.lookback_prior`; it is then
        decided, late, when its class probability given all views so far exceeds the threshold,
        and its decision's ``step`` exceeds its ``steps``).
    estimator : {"isam2", "ekf"}, optional
        Overrides the decoder's estimator.
    Q : array-like, shape (9, 9), optional
        Process noise on ``s = (omega, t, x)`` (rad^2, m^2); the paper's by default.
    R : array-like, shape (2, 2), optional
        Observation noise (px^2); the paper's ``diag(10, 10)`` by default.
    Q_hold : array-like, shape (2, 6, 6), optional
        The receiver's pose drift per period while it holds during the stationary execution
        (rad^2, m^2), which the initialisation counts (``noise.Q_hold`` of ``fgmc-episode/1``);
        ``None`` (default): it holds exactly. Declare it for a hovering robot.
    policy : str or Policy or None
        ``"mcts"`` (default), ``"greedy"``, ``"random"``, ``"stay"``, any object with
        ``plan(belief, rng) -> (u, PlanInfo)``, or ``None`` (then :meth:`plan` is refused: the
        robot chooses its moves itself).
    params : DPWParams, optional
        MCTS settings of a policy given by name (default: the paper's, or
        :data:`~fg_motioncomm.planners.HOLD_ITERATIONS` iterations where it may hold).
    prior : GaussianMixtureBelief, optional
        Start (the first symbol) from this belief instead of the stationary execution.
    symbols : int, optional
        A message of ``L`` symbols: after ``L`` symbols :meth:`step` is refused. ``None`` with
        ``executions_per_symbol``: symbols go on until the caller stops.
    executions_per_symbol : int, optional
        A message of symbols ``R`` executions (``S = R n`` steps) long (1 when only ``symbols``
        is given). Neither given: a single class, however many steps.
    hold : bool
        In a message: after the stationary execution the receiver holds still through the whole
        message, where the stationary execution saw the sender (:meth:`plan` returns no control
        without asking the policy, and the steps are predicted with the hold's noise,
        :func:`~fg_motioncomm.running.symbol.hold_noise` of ``Q_hold``).
    hold_action : bool, optional
        In a message: a policy named by ``policy`` (``"mcts"``, ``"greedy"``) may choose, step by
        step, to hold instead of moving (its belief MDP predicts a hold with the hold's noise,
        :func:`~fg_motioncomm.planners.with_hold`), and once the current symbol is decided the
        receiver holds to the symbol's end without asking the policy: the policy's reward is the
        current symbol's entropy alone, so a move then would only add pose uncertainty, which
        the next symbol pays for. ``None`` (default): :func:`default_hold_action` in a message
        (on for ``"mcts"`` and ``"greedy"`` unless ``hold``), off for a single class.

    Raises
    ------
    InputError
        An unknown estimator, decoder or policy, noise of the wrong shape, a bad ``symbols`` or
        ``R``, no ``rng``, or ``hold`` / ``hold_action`` asked of a single class.

    Examples
    --------
    >>> rx = Receiver(load_codebook("paper"), paper_camera(), rng=0, decoder="paper")   # doctest: +SKIP
    >>> for z in views:                   # n + 1 pixels (or None) of the stationary execution
    ...     rx.observe_stationary(z)
    >>> u = rx.plan()                     # apply it, then:
    >>> rx.step(u, z_next)                # z_next may be None
    >>> rx.posterior, rx.decision, rx.estimate.t
    >>> msg = Receiver(load_codebook("paper"), paper_camera(), rng=0, symbols=4)   # doctest: +SKIP
    >>> while not msg.done:   # a planned hold (``msg.holding``) must be flown as one
    ...     u = msg.plan(); msg.step(u, z_held() if msg.holding else z_after(u))
    >>> [s.decoded for s in msg.symbols]
    """

    def __init__(
        self,
        codebook: Codebook,
        camera: Camera,
        *,
        rng: np.random.Generator | int,
        decoder: DecoderSpec | str | None = None,
        estimator: str | None = None,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        Q_hold: ArrayLike | None = None,
        policy: str | Policy | None = "mcts",
        params: DPWParams | None = None,
        prior: GaussianMixtureBelief | None = None,
        symbols: int | None = None,
        executions_per_symbol: int | None = None,
        hold: bool = False,
        hold_action: bool | None = None,
    ) -> None:
        self.codebook = codebook
        self.camera = camera
        self.decoder = resolve_decoder(decoder).with_estimator(estimator)
        self.message = symbols is not None or executions_per_symbol is not None
        self.hold = bool(hold)
        if not self.message and (self.hold or hold_action):
            key = "hold" if self.hold else "hold_action"
            raise InputError(f"{key}: applies to a message (give symbols or executions_per_symbol)")
        if hold_action is None:
            hold_action = self.message and default_hold_action(self.hold, (policy,))
        self.hold_action = bool(hold_action) and not self.hold
        self._planned_hold = False  # the last plan chose to hold
        executions = 1 if executions_per_symbol is None else executions_per_symbol
        self.executions_per_symbol = check_executions_per_symbol(executions)
        if symbols is not None and (isinstance(symbols, bool) or int(symbols) < 1):
            raise InputError(f"symbols: must be a positive integer, got {short_repr(symbols)}")
        self.n_symbols = None if symbols is None else int(symbols)
        #: Steps per symbol, ``R n``; ``None`` for a single class (no boundary).
        self.steps_per_symbol = self.executions_per_symbol * codebook.n if self.message else None
        self.rng = require_rng(rng)
        self._options = {"Q": Q, "R": R, "Q_hold": Q_hold, "decoder": self.decoder}
        self._rx = SymbolDecoder(codebook, camera, policy=None, rng=self.rng, prior=prior, **self._options)  # type: ignore[arg-type]
        if isinstance(policy, str):
            held = hold_noise(self._rx.Q_hold) if self.hold_action else None
            policy = make_receiver_policy(
                policy, codebook, camera, self._rx.Q, self._rx.R, params, held, decoder=self.decoder
            )
        self.policy: Policy | None = policy
        self._rx.policy = policy
        self._first = self._rx
        self.symbols: list[SymbolDecoding] = []
        self._first_step = 0
        self._restarts: list[tuple[int, int, str]] = []
        # open erased symbols and, per component of the current belief, their class given it (N, J, M)
        self._open: list[int] = []
        self._labels: Array | None = None
        # per open symbol, the share of its probability frozen when modes were left out, and its value (J,), (J, M)
        self._frozen_share = np.zeros(0)
        self._frozen = np.zeros((0, codebook.M))

    # ------------------------------------------------------------------ feeding

    def observe_stationary(self, z: ArrayLike | None) -> GaussianMixtureBelief | None:
        """The next view of the stationary execution (:meth:`Receiver.observe_stationary`)."""
        return self._rx.observe_stationary(z)

    def plan(self) -> Array:
        """The control to apply next, planned on the current symbol's belief (:meth:`Receiver.plan`).

        With :attr:`hold`, no control (zeros) and a ``"hold"`` plan record, without the policy.
        With :attr:`hold_action`, the same once the current symbol is decided (:attr:`decision`),
        and otherwise the policy's plan, which may choose the hold action. A plan that holds
        (``last_plan.hold``) makes the next :meth:`step` a held one.
        """
        self._check_open()
        if self.hold or (self.hold_action and self._rx.decision is not None):  # decided: nothing left to learn
            self._rx.last_plan = PlanInfo("hold", -1, hold=True)
            self._planned_hold = True
            return np.zeros(6)
        u = self._rx.plan()
        assert self._rx.last_plan is not None
        self._planned_hold = bool(self._rx.last_plan.hold)
        return u

    @property
    def holding(self) -> bool:
        """Whether the next :meth:`step` (without its own ``hold``) is held: :attr:`hold`, or the last plan held."""
        return self.hold or self._planned_hold

    def step(self, u: ArrayLike, z: ArrayLike | None, hold: bool | None = None) -> GaussianMixtureBelief:
        """Apply ``u``, take ``z`` (:meth:`Receiver.step`); at a symbol's last step, close it and start the next.

        ``hold``: whether the receiver held still at this step (predicted with the hold's noise);
        ``None`` (default): :attr:`holding` (:attr:`hold`, or the last :meth:`plan` chose to hold).

        Returns
        -------
        GaussianMixtureBelief
            The belief after the step, its ``k`` the global step count (at a symbol's last step:
            the finished symbol's, before the boundary; :attr:`belief`, whose ``k`` counts the
            symbol's steps as the planner needs, is then already the next symbol's prior).

        Raises
        ------
        InputError
            The message's ``symbols`` are all decoded, or as :meth:`Receiver.step`.
        """
        self._check_open()
        offset = self._first_step
        held = self.holding if hold is None else bool(hold)
        self._planned_hold = False
        b = self._rx.step(u, z, hold=held)
        self._check_lookback(b)
        if self._rx.k == self.steps_per_symbol:
            self._close_symbol()
        if offset == 0:
            return b
        return GaussianMixtureBelief.trusted(b.mean, b.cov, b.log_weights, offset + b.k, b.classes, b.n_classes)

    def _check_open(self) -> None:
        if self.done:
            raise InputError(f"receiver: the message's {self.n_symbols} symbols are all decoded")

    def _check_lookback(self, b: GaussianMixtureBelief) -> None:
        """Decide every open erased symbol whose class probability given all views passes the threshold."""
        if not self._open:
            return
        labels = self._labels
        if labels is None or labels.shape[0] != b.mean.shape[0]:  # the estimator changed the components
            self._keep_columns([])
            self._labels = None
            return
        w = np.exp(b.log_weights - b.log_weights.max())
        live = np.einsum("i,ijm->jm", w / w.sum(), labels)
        p = (1.0 - self._frozen_share)[:, None] * live + self._frozen_share[:, None] * self._frozen
        keep = []
        for col, j in enumerate(self._open):
            m = int(np.argmax(p[col]))
            if above_threshold(p[col, m], self.threshold):
                sym = self.symbols[j]
                step = self._first_step + self._rx.k - sym.first_step
                decision = Decision(self.codebook.class_names[m], m, float(p[col, m]), step)
                self.symbols[j] = dataclasses.replace(sym, decision=decision)
            else:
                keep.append(col)
        self._keep_columns(keep)
        self._labels = labels[:, keep] if self._open else None

    def _keep_columns(self, keep: Sequence[int] | Array) -> None:
        """Keep only the open symbols at these column indices (their frozen parts too)."""
        keep = list(np.flatnonzero(keep) if isinstance(keep, np.ndarray) and keep.dtype == bool else keep)
        self._open = [self._open[c] for c in keep]
        self._frozen_share = self._frozen_share[keep]
        self._frozen = self._frozen[keep]

    def _close_symbol(self) -> None:
        rx = self._rx
        b = rx.belief
        self._restarts += [(self._first_step + k, h, msg) for k, h, msg in rx.restarts]
        decision = rx.decision
        erased = decision is None
        self.symbols.append(SymbolDecoding(len(self.symbols), self._first_step, rx.k, b.weights.copy(), decision))
        self._first_step += rx.k
        if self.done:
            return
        waypoints = np.asarray(self.codebook.waypoints)
        if self.lookback and (erased or self._open):
            M = self.codebook.M
            labels = self._labels if self._labels is not None else np.zeros((b.mean.shape[0], 0, M))
            prior, mode_labels, (mass, dropped) = lookback_prior(b, waypoints, labels, erased, self.max_modes)
            if erased:
                self._open.append(len(self.symbols) - 1)
                self._frozen_share = np.append(self._frozen_share, 0.0)
                self._frozen = np.vstack([self._frozen, np.zeros(M)])
            if mass > 0:  # the left-out modes' share is frozen at their labels
                share = self._frozen_share + (1.0 - self._frozen_share) * mass
                added = ((1.0 - self._frozen_share) * mass)[:, None] * dropped
                frozen = self._frozen_share[:, None] * self._frozen + added
                self._frozen_share, self._frozen = share, frozen / share[:, None]
            # a symbol whose classes every mode now weighs alike can no longer be told apart: closed
            w_modes = np.exp(np.logaddexp.reduce(prior.log_weights.reshape(-1, M), axis=1))
            marginal = np.einsum("p,pjm->jm", w_modes, mode_labels)
            informative = np.abs(mode_labels - marginal).max(axis=(0, 2)) > LOOKBACK_SPREAD
            self._keep_columns(informative)
            self._labels = np.repeat(mode_labels[:, informative], M, axis=0) if self._open else None
        else:
            prior = next_symbol_prior(b, waypoints, self.max_modes)
        self._rx = SymbolDecoder(
            self.codebook, self.camera, policy=self.policy, rng=self.rng, prior=prior, **self._options
        )  # type: ignore[arg-type]
        self._prev = rx

    # ------------------------------------------------------------------ reading

    @property
    def threshold(self) -> float:
        """The per-symbol decision threshold (the spec's)."""
        return self.decoder.threshold

    @property
    def max_modes(self) -> int:
        """Most pose modes carried across a boundary (the spec's ``message.max_modes``)."""
        return int(self.decoder.message.max_modes)

    @property
    def lookback(self) -> bool:
        """Whether erased symbols stay open to later evidence (the spec's ``message.lookback``)."""
        return bool(self.decoder.message.lookback)

    @property
    def done(self) -> bool:
        """Whether all ``symbols`` (when the length is known) are closed."""
        return self.n_symbols is not None and len(self.symbols) >= self.n_symbols

    @property
    def initialised(self) -> bool:
        """Whether the first symbol's belief exists."""
        return self._rx.initialised

    @property
    def belief(self) -> GaussianMixtureBelief:
        """The current symbol's belief (after a boundary: the next symbol's prior)."""
        return self._rx.belief

    @property
    def symbol(self) -> int:
        """Position of the symbol being decoded (``len(symbols)``)."""
        return len(self.symbols)

    @property
    def k(self) -> int:
        """Steps taken since initialisation, all symbols."""
        return self._first_step + (0 if self.done else self._rx.k)

    @property
    def posterior(self) -> Array:
        """The current symbol's class probabilities, shape (M,)."""
        return self._rx.posterior

    @property
    def decision(self) -> Decision | None:
        """The current symbol's decision if it ended now (:attr:`Receiver.decision`), ``None``: not decided now."""
        return None if self.done else self._rx.decision

    @property
    def decoded(self) -> list[int | None]:
        """Decided class index of every closed symbol, ``None`` for an erasure."""
        return [s.decoded for s in self.symbols]

    @property
    def last_plan(self) -> PlanInfo | None:
        """The policy's info record of the last :meth:`plan`."""
        return self._rx.last_plan if self._rx.last_plan is not None else getattr(self, "_prev", self._rx).last_plan

    @property
    def last_step_seconds(self) -> float:
        """Estimator time of the last step (s)."""
        rx = self._rx if self._rx.k else getattr(self, "_prev", self._rx)
        return rx.last_step_seconds

    @property
    def restarts(self) -> tuple[tuple[int, int, str], ...]:
        """Restarted estimator graphs, with global step numbers."""
        current = [] if self.done else [(self._first_step + k, h, m) for k, h, m in self._rx.restarts]
        return tuple(self._restarts + current)

    @property
    def estimator(self) -> str:
        """The estimator's name."""
        return self._rx.estimator

    @property
    def first_receiver(self) -> SymbolDecoder:
        """The first symbol's decoder (holds the initialisation and the noise model)."""
        return self._first

    @property
    def Q(self) -> Array:
        """Process noise (9, 9) the receiver decodes with (rad^2, m^2)."""
        return self._first.Q

    @property
    def R(self) -> Array:
        """Pixel noise (2, 2) (px^2)."""
        return self._first.R

    @property
    def Q_hold(self) -> Array | None:
        """The hover's noise during the stationary execution, ``(walk, jitter)``, or ``None``."""
        return self._first.Q_hold

    @property
    def class_names(self) -> tuple[str, ...]:
        """The codebook's classes: the order of :attr:`posterior`."""
        return tuple(self.codebook.class_names)

    @property
    def policy_name(self) -> str | None:
        """The policy's name, ``None`` without one."""
        return None if self.policy is None else self.policy.name

    @property
    def estimate(self) -> Estimate:
        """Pose and covariance of the most probable component of the most probable class (current symbol)."""
        return self._rx.estimate

    @property
    def log(self) -> EpisodeLog:
        """What a single-class receiver was given so far, as a ``fgmc-episode/1`` log (no truth).

        ``fgmc replay`` of it reproduces the beliefs (it records the decoder spec). A message's log
        is written by :func:`~fg_motioncomm.running.message.run_message`, which knows its schedule.

        Raises
        ------
        InputError
            A message receiver, or as :attr:`SymbolDecoder.log <fg_motioncomm.running.symbol.SymbolDecoder.log>`.
        """
        if self.message:
            raise InputError("log: a message receiver's log is written by run_message (it records the schedule)")
        return self._rx.log


