"""Messages: symbol streams decoded symbol by symbol, carrying the pose across (``docs/messages.md``).

A *message* is a sequence of codebook classes (symbols). After one stationary execution (the
initialisation of Sec. IV, flown with the first symbol's class) the sender flies every symbol for
``R`` executions (``S = R n`` steps); the first step of each later symbol goes from the finished
class's ``w[n]`` through the shared first waypoint ``w[0]`` to the new class's ``w[1]``
(:func:`~fg_motioncomm.models.sender.message_via`).

The receiver (:class:`MessageReceiver`) decodes one symbol at a time with the ordinary
:class:`~fg_motioncomm.running.receiver.Receiver` and, at each symbol boundary, turns the
finished symbol's belief into the next symbol's prior (:func:`next_symbol_prior`):

1. **shift**: every component of class ``c`` has its sender at ``w_c[n]``; moving its sender mean
   by ``w[0] - w_c[n]`` (exact: the waypoints are known) makes every component describe the
   sender at the shared waypoint, where all classes pass;
2. **collapse**: components are merged by moment matching per pose mode (greedy, heaviest first,
   a component joins a mode when its Mahalanobis distance under the summed covariances is below
   :data:`MERGE_GATE`); at most ``max_modes`` modes are kept and modes below
   :data:`DROP_WEIGHT` are dropped;
3. **re-expand**: every mode is given every class, with its weight split equally, at ``k = 0``
   of the next symbol's schedule (sender at ``w[0]``, next step to ``w[1]``).

The estimator is rebuilt from that prior (for iSAM2: new graphs started from the belief, as a
restart does; the EKF just takes the belief). The planner keeps planning on the current belief.

**Decision rule per symbol.** A symbol is decided at its end, from all its views: it is *decided*
when its most probable class's probability exceeds the threshold at its last step, and the
decision's step is the first of the unbroken run of steps (``0 .. S``; 0 is its prior) up to the
end in which that class did (the single-class rule, :attr:`Receiver.decision`,
:func:`~fg_motioncomm.metrics.final_decision`). A symbol above the threshold at no step, or whose
probability fell back below it before the end, is an *erasure* at its end (which the views after
it may still decide, ``lookback``). The sender cannot know when the receiver decided, so every
symbol is flown for its full ``R`` executions regardless, and waiting for its end costs no time.

**Text.** :func:`text_to_symbols` sends the UTF-8 bytes of a text uncoded, each byte as
:func:`digits_per_byte` base-``C`` digits, most significant first, digit ``d`` being the ``d``-th
class of the codebook; the receiver is told the number of symbols (no header, no checksum).
``fgmc send`` codes the text by default (:mod:`fg_motioncomm.formats.text_code`: blocks with parity
symbols, decoded from every symbol's class probabilities).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief, normalize_log_weights
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.decoder import DEFAULT_DECODER, DecoderSpec, resolve_decoder
from fg_motioncomm.estimators.mixture import moment_match
from fg_motioncomm.estimators.settings import MessageSettings
from fg_motioncomm.formats.codebook import Codebook
from fg_motioncomm.formats.episode import EpisodeLog, Schedule
from fg_motioncomm.formats.jsonio import join_list, short_repr
from fg_motioncomm.geometry import Array
from fg_motioncomm.metrics import Decision, above_threshold
from fg_motioncomm.models.camera import Camera
from fg_motioncomm.planners.base import PlanInfo, Policy
from fg_motioncomm.randomness import require_rng
from fg_motioncomm.running.receiver import Receiver, hold_noise, make_receiver_policy, planner_record
from fg_motioncomm.scenario import MESSAGE_HOLD, MESSAGE_HOLD_ACTION

if TYPE_CHECKING:
    from fg_motioncomm.planners import DPWParams
    from fg_motioncomm.running.closed_loop import StepRecord
    from fg_motioncomm.running.world import World

#: Squared Mahalanobis distance (9 dof) under which a component joins a pose mode: the 99 % quantile.
MERGE_GATE = 21.67
#: Modes lighter than this (after normalisation) are dropped at a symbol boundary.
DROP_WEIGHT = 1e-3
#: Default most pose modes kept across a symbol boundary (the ``default`` decoder's ``message.max_modes``).
MAX_MODES = MessageSettings().max_modes
#: Most pose modes carried across a boundary while erased symbols are open to later evidence
#: (:func:`lookback_prior`).
LOOKBACK_MAX_MODES = 6
#: An open erased symbol is closed (stays erased) when no mode's class distribution for it differs
#: from its marginal by more than this: later views can no longer tell its classes apart.
LOOKBACK_SPREAD = 1e-3
#: Seconds per step (one waypoint segment), for the bit rate.
STEP_SECONDS = 7.0


#: The policies that search the belief MDP and so may choose the hold action.
SEARCHES = ("mcts", "greedy")


def default_hold_action(hold: bool, policies: Sequence[object]) -> bool:
    """Whether a message's planner may choose to hold when it is not told.

    Parameters
    ----------
    hold : bool
        The receiver holds throughout (``--hold``): then there is nothing to choose.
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


def parse_message(value: str, codebook: Codebook) -> tuple[int, ...]:
    """Class indices of ``"CLASS,CLASS,..."`` (``fgmc run --message``).

    Raises
    ------
    InputError
        ``message: ...`` naming an empty entry or a class not in the codebook.
    """
    names = [v.strip() for v in str(value).split(",")]
    out = []
    for i, name in enumerate(names):
        if not name:
            raise InputError(f"message: entry {i} of {short_repr(value)} is empty (expected CLASS,CLASS,...)")
        if name not in codebook.class_names:
            raise InputError(
                f"message: {name!r} (entry {i}) is not a class of codebook {codebook.name!r} "
                f"({join_list(codebook.class_names)})"
            )
        out.append(codebook.class_names.index(name))
    return tuple(out)


def check_executions_per_symbol(R: int) -> int:
    """``R`` if it is a positive integer, else ``InputError`` (``executions_per_symbol: ...``)."""
    if isinstance(R, bool) or not isinstance(R, int | np.integer) or R < 1:
        raise InputError(f"executions_per_symbol: must be a positive integer, got {short_repr(R)}")
    return int(R)


# ----------------------------------------------------------------------------- the symbol boundary


def _group_modes(
    mean: Array, cov: Array, weights: Array, groups: Array, max_modes: int, gate: float, drop: float
) -> list[tuple[float, Array, Array, list[int]]]:
    """Greedy pose modes, heaviest first: ``(weight, mean, cov, members)`` per mode.

    A component joins the mode of the heaviest unassigned component ``head`` when it is in the
    same ``group`` as ``head``, their attitudes differ by less than pi and their squared
    Mahalanobis distance under ``cov_head + cov_i`` is below ``gate``. At most ``max_modes``
    modes; a mode lighter than ``drop`` ends the list (the heaviest is always kept).
    """
    left = list(np.argsort(-weights, kind="stable"))
    modes: list[tuple[float, Array, Array, list[int]]] = []
    while left and len(modes) < int(max_modes):
        head = left[0]
        members = []
        for i in left:
            d = mean[i] - mean[head]
            if i == head or (
                groups[i] == groups[head]
                and np.linalg.norm(d[0:3]) < math.pi
                and d @ np.linalg.solve(cov[head] + cov[i], d) < gate
            ):
                members.append(i)
        left = [i for i in left if i not in members]
        wm = weights[members]
        total = float(wm.sum())
        if modes and total < drop:
            break
        mu, P = moment_match(wm, mean[members], cov[members])
        modes.append((total, mu, P, members))
    return modes


def _shifted(belief: GaussianMixtureBelief, waypoints: Array) -> tuple[Array, Array, Array]:
    """Step 1 of the boundary: means with every sender moved to ``w[0]``, covariances, normalised weights."""
    n = waypoints.shape[1] - 1
    mean = np.array(belief.mean, dtype=float)
    mean[:, 6:9] += waypoints[0, 0] - waypoints[np.asarray(belief.classes), n]
    lw = np.asarray(belief.log_weights, dtype=float)
    weights = np.exp(lw - lw.max())
    return mean, np.asarray(belief.cov, dtype=float), weights / weights.sum()


def collapse_modes(
    belief: GaussianMixtureBelief,
    waypoints: ArrayLike,
    max_modes: int = MAX_MODES,
    gate: float = MERGE_GATE,
    drop: float = DROP_WEIGHT,
) -> tuple[Array, Array, Array]:
    """Steps 1-2 of the boundary: shift every sender to ``w[0]``, merge components into pose modes.

    Parameters
    ----------
    belief : GaussianMixtureBelief
        The finished symbol's belief after its last step (component ``i``'s sender at
        ``w[classes[i], n]``).
    waypoints : array-like, shape (M, n + 1, 3)
        Codebook waypoints (m).
    max_modes : int
        Most modes kept (``>= 1``).
    gate : float
        Squared Mahalanobis distance under ``cov_head + cov_i`` below which component ``i`` joins
        the mode of the heaviest unassigned component ``head``.
    drop : float
        Modes with less normalised weight are dropped (the heaviest is always kept).

    Returns
    -------
    mean : ndarray, shape (P, 9)
    cov : ndarray, shape (P, 9, 9)
    log_weights : ndarray, shape (P,)
        Normalised; heaviest mode first.
    """
    if int(max_modes) < 1:
        raise InputError(f"max_modes: must be at least 1, got {max_modes}")
    mean, cov, weights = _shifted(belief, np.asarray(waypoints, dtype=float))
    modes = _group_modes(mean, cov, weights, np.zeros(len(weights), dtype=int), max_modes, gate, drop)
    tot = np.array([m[0] for m in modes])
    return np.stack([m[1] for m in modes]), np.stack([m[2] for m in modes]), normalize_log_weights(np.log(tot))


def _expand(mean: Array, cov: Array, lw: Array, M: int) -> GaussianMixtureBelief:
    """Step 3: every mode given every class, weights ``w_p / M``, mode-major, ``k = 0``."""
    P = mean.shape[0]
    return GaussianMixtureBelief(
        np.repeat(mean, M, axis=0),
        np.repeat(cov, M, axis=0),
        normalize_log_weights(np.repeat(lw, M) - math.log(M)),
        0,
        np.tile(np.arange(M), P),
        M,
    )


def next_symbol_prior(
    belief: GaussianMixtureBelief, waypoints: ArrayLike, max_modes: int = MAX_MODES
) -> GaussianMixtureBelief:
    """The next symbol's prior: :func:`collapse_modes`, then every mode re-expanded over every class.

    Returns
    -------
    GaussianMixtureBelief
        ``P x M`` components at ``k = 0``, mode-major (component ``p M + m`` is mode ``p`` with class
        ``m``), weights ``w_p / M``; with one mode, one component per class (the paper's layout).
    """
    M = int(np.asarray(waypoints).shape[0])
    return _expand(*collapse_modes(belief, waypoints, max_modes), M)


def lookback_prior(
    belief: GaussianMixtureBelief,
    waypoints: ArrayLike,
    labels: Array,
    erased: bool,
    max_modes: int = MAX_MODES,
    cap: int = LOOKBACK_MAX_MODES,
) -> tuple[GaussianMixtureBelief, Array, tuple[float, Array | None]]:
    """The next symbol's prior when erased symbols stay open to later evidence.

    Like :func:`next_symbol_prior`, but every component carries, for each *open* erased symbol
    ``j``, the distribution of that symbol's class given the component (``labels``), and the modes
    carry the weighted average of their members' (moment matching of the joint of pose and those
    classes). When the finished symbol is itself an erasure it becomes open: each component is
    labelled by its own class, and components of different classes are not merged, so that the
    pose each class implies stays a mode of its own and the next symbols' views can tell them
    apart (``docs/messages.md``, "Erasures resolved later"). More generally, two components are
    merged only when they agree on every open symbol's most probable class.

    Parameters
    ----------
    belief : GaussianMixtureBelief
        The finished symbol's belief (``N`` components).
    waypoints : array-like, shape (M, n + 1, 3)
    labels : ndarray, shape (N, J, M)
        Per component, the class distribution of each of the ``J`` open symbols.
    erased : bool
        Whether the finished symbol is an erasure (it is then appended as open symbol ``J``).
    max_modes : int
        Modes kept when no symbol is open (as :func:`next_symbol_prior`).
    cap : int
        Modes kept while symbols are open (at least ``max_modes``).

    Returns
    -------
    prior : GaussianMixtureBelief
        ``P x M`` components, mode-major, at ``k = 0``.
    mode_labels : ndarray, shape (P, J or J + 1, M)
        The labels of the prior's modes (component ``p M + m`` has mode ``p``'s).
    dropped : (float, ndarray of shape (J or J + 1, M) or None)
        The share of the belief's weight in the modes left out (cap or :data:`DROP_WEIGHT`), and
        its label average (``None`` when nothing was left out). The receiver keeps that share of
        each open symbol's probability frozen at these labels (no later view can move it), so that
        leaving modes out cannot make a late decision more confident than the evidence.
    """
    w = np.asarray(waypoints, dtype=float)
    M = w.shape[0]
    classes = np.asarray(belief.classes)
    labels = np.asarray(labels, dtype=float).reshape(len(classes), -1, M)
    if erased:
        labels = np.concatenate([labels, np.eye(M)[classes][:, None, :]], axis=1)
    mean, cov, weights = _shifted(belief, w)
    # components that disagree on an open symbol's most probable class are never merged
    groups = np.zeros(len(classes), dtype=int)
    if labels.shape[1]:
        groups = np.unique(np.argmax(labels, axis=2), axis=0, return_inverse=True)[1].reshape(-1)
    limit = max(int(max_modes), int(cap)) if labels.shape[1] else int(max_modes)
    modes = _group_modes(mean, cov, weights, groups, limit, MERGE_GATE, DROP_WEIGHT)
    tot = np.array([m[0] for m in modes])
    mode_labels = np.stack([np.einsum("i,ijm->jm", weights[m[3]] / m[0], labels[m[3]]) for m in modes])
    dropped = np.ones(len(classes), dtype=bool)
    dropped[[i for m in modes for i in m[3]]] = False
    mass = float(weights[dropped].sum())
    dropped_labels = np.einsum("i,ijm->jm", weights[dropped] / mass, labels[dropped]) if mass > 0 else None
    lw = normalize_log_weights(np.log(tot))
    prior = _expand(np.stack([m[1] for m in modes]), np.stack([m[2] for m in modes]), lw, M)
    return prior, mode_labels, (mass, dropped_labels)


# ----------------------------------------------------------------------------- the receiver


@dataclass(frozen=True)
class SymbolDecoding:
    """What the receiver made of one symbol.

    Attributes
    ----------
    index : int
        Position in the message (0-based).
    first_step : int
        Steps of the message before this symbol's first (global step count).
    steps : int
        Steps of this symbol taken (``S``, fewer only if the run stopped inside it).
    posterior : ndarray, shape (M,)
        Class probabilities after the symbol's last step.
    decision : Decision or None
        The class above the threshold at the symbol's end, its probability then, and the step
        (``0 .. S``) since which it was, unbroken (module docstring; a late decision by the
        look-back: its step counted from the symbol's first and beyond ``S``); ``None`` = erasure.
    """

    index: int
    first_step: int
    steps: int
    posterior: Array
    decision: Decision | None

    @property
    def decoded(self) -> int | None:
        """The decided class index, ``None`` for an erasure."""
        return None if self.decision is None else self.decision.class_index

    def to_dict(self, class_names: Sequence[str], sent: int | None = None) -> dict:
        """``{"position", "decided", "p", "step", "steps", "posterior"}`` (and ``"class"``: the one sent)."""
        d = self.decision
        out = {
            "position": self.index,
            "decided": None if d is None else d.class_name,
            "p": None if d is None else float(d.probability),
            "step": None if d is None else int(d.step),
            "steps": int(self.steps),
            "posterior": [float(p) for p in self.posterior],
        }
        if sent is not None:
            out = {"class": class_names[sent], **out}
        return out


class MessageReceiver:
    """An online decoder of a symbol stream: a :class:`Receiver` per symbol, the pose carried across.

    Parameters
    ----------
    codebook : Codebook
    camera : Camera
    rng : numpy.random.Generator or int
        The policy's random stream (required; one stream serves every symbol).
    decoder : DecoderSpec or str, optional
        How every symbol is decoded (default the ``default`` preset): its ``threshold`` is the
        per-symbol decision threshold (module docstring), ``message.max_modes`` the most pose
        modes carried across a boundary (:func:`next_symbol_prior`), and ``message.lookback``
        whether an erased symbol stays open to the evidence of the symbols after it
        (:func:`lookback_prior`; it is then decided, late, when its class probability given all
        views so far exceeds the threshold, and its decision's ``step`` exceeds its ``steps``).
    estimator : {"isam2", "ekf"}, optional
        Overrides the decoder's estimator.
    executions_per_symbol : int
        ``R``: executions per symbol (``S = R n`` steps).
    symbols : int, optional
        ``L``, the message length the receiver was told; after ``L`` symbols :meth:`step` is
        refused. ``None``: symbols go on until the caller stops.
    policy : str or Policy or None
        As for :class:`Receiver`; one policy serves every symbol.
    params : DPWParams, optional
        MCTS settings of a policy given by name.
    prior : GaussianMixtureBelief, optional
        Start the first symbol from this belief instead of the stationary execution.
    hold : bool
        ``True``: after the stationary execution the receiver holds still through the whole
        message, where the stationary execution saw the sender (:meth:`plan` returns no control
        without asking the policy, and the steps are predicted with the hold's noise,
        :func:`~fg_motioncomm.running.receiver.hold_noise` of ``Q_hold``). ``False``: the policy
        moves it throughout. Default :data:`~fg_motioncomm.scenario.MESSAGE_HOLD`.
    hold_action : bool
        ``True``: a policy named by ``policy`` (``"mcts"``, ``"greedy"``) may choose, step by
        step, to hold instead of moving (its belief MDP predicts a hold with the hold's noise,
        :func:`~fg_motioncomm.planners.with_hold`), and once the current symbol is decided the
        receiver holds to the symbol's end without asking the policy: the policy's reward is the
        current symbol's entropy alone, so a move then would only add pose uncertainty, which
        the next symbol pays for. A step whose plan says ``hold`` is predicted with the hold's
        noise. ``None`` (default): :func:`default_hold_action` (on for ``"mcts"`` and
        ``"greedy"`` unless ``hold``; off for a policy object).
    Q, R, Q_hold : array-like, optional
        The noise model, as for :class:`Receiver`.

    Examples
    --------
    >>> rx = MessageReceiver(load_codebook("paper"), paper_camera(), symbols=4)   # doctest: +SKIP
    >>> for z in views: rx.observe_stationary(z)
    >>> while not rx.done:   # a planned hold (``rx.holding``) must be flown as one
    ...     u = rx.plan(); rx.step(u, z_held() if rx.holding else z_after(u))
    >>> [s.decoded for s in rx.symbols]
    """

    def __init__(
        self,
        codebook: Codebook,
        camera: Camera,
        *,
        rng: np.random.Generator | int,
        decoder: DecoderSpec | str | None = None,
        estimator: str | None = None,
        executions_per_symbol: int = 1,
        symbols: int | None = None,
        policy: str | Policy | None = "mcts",
        params: DPWParams | None = None,
        prior: GaussianMixtureBelief | None = None,
        hold: bool = MESSAGE_HOLD,
        hold_action: bool | None = None,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        Q_hold: ArrayLike | None = None,
    ) -> None:
        self.codebook = codebook
        self.decoder = resolve_decoder(decoder).with_estimator(estimator)
        self.hold = bool(hold)
        if hold_action is None:
            hold_action = default_hold_action(self.hold, (policy,))
        self.hold_action = bool(hold_action) and not self.hold
        self._planned_hold = False  # the last plan chose to hold
        self.camera = camera
        self.executions_per_symbol = check_executions_per_symbol(executions_per_symbol)
        if symbols is not None and (isinstance(symbols, bool) or int(symbols) < 1):
            raise InputError(f"symbols: must be a positive integer, got {short_repr(symbols)}")
        self.n_symbols = None if symbols is None else int(symbols)
        self.steps_per_symbol = self.executions_per_symbol * codebook.n
        self.rng = require_rng(rng)
        self._options = {"Q": Q, "R": R, "Q_hold": Q_hold, "decoder": self.decoder}
        self._rx = Receiver(codebook, camera, policy=None, rng=self.rng, prior=prior, **self._options)  # type: ignore[arg-type]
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
        self._rx = Receiver(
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
    def first_receiver(self) -> Receiver:
        """The first symbol's :class:`Receiver` (holds the initialisation and the noise model)."""
        return self._first


def symbol_events(symbols: Sequence[SymbolDecoding]) -> list[SymbolDecoding]:
    """The symbols in the order the receiver reported them: each at its end, a late decision again when it came.

    A symbol decided after its end (by later symbols' views, :class:`MessageReceiver`'s
    ``lookback``) appears twice: first as the erasure it was at its end, then with its decision,
    after the symbols closed before that step (at one step, a late decision comes before the close).
    """
    events = []
    for s in symbols:
        late = s.decision is not None and s.decision.step > s.steps
        events.append((s.first_step + s.steps, 1, dataclasses.replace(s, decision=None) if late else s))
        if late:
            events.append((s.first_step + s.decision.step, 0, s))
    return [e[2] for e in sorted(events, key=lambda e: (e[0], e[1]))]


# ----------------------------------------------------------------------------- closed loop


@dataclass(frozen=True)
class MessageResult:
    """A closed-loop message episode.

    Attributes
    ----------
    log : EpisodeLog
        With ``schedule`` and ``truth.message``.
    message : tuple of int
        The classes sent.
    symbols : list of SymbolDecoding
    beliefs : list of GaussianMixtureBelief
        After 0, 1, ..., K global steps (at a symbol's last step: that symbol's final belief).
    steps : list of StepRecord
        ``k`` is the global step.
    policy, estimator : str
    restarts : tuple of (step, hypothesis, message)
    decoder : DecoderSpec
        The spec it decoded with (recorded in the log's ``decoder``).
    """

    log: EpisodeLog
    message: tuple[int, ...]
    symbols: list[SymbolDecoding]
    beliefs: list[GaussianMixtureBelief]
    steps: list[StepRecord]
    policy: str
    estimator: str
    restarts: tuple[tuple[int, int, str], ...] = ()
    decoder: DecoderSpec = DEFAULT_DECODER

    @property
    def decoded(self) -> list[int | None]:
        """Decided class per symbol (``None`` = erasure)."""
        return [s.decoded for s in self.symbols]

    @property
    def symbols_correct(self) -> int:
        """Symbols decided to the class sent."""
        return sum(d == m for d, m in zip(self.decoded, self.message, strict=True))

    @property
    def erasures(self) -> int:
        """Symbols without a decision."""
        return sum(d is None for d in self.decoded)

    @property
    def plan_seconds(self) -> Array:
        """Planning time of each step (s), shape (K,)."""
        return np.array([s.plan.search_time_s for s in self.steps])


def run_message(
    codebook: Codebook,
    world: World,
    policy: Policy | str,
    message: Sequence[int],
    *,
    decoder: DecoderSpec | str | None = None,
    estimator: str | None = None,
    executions_per_symbol: int = 1,
    seed: int | np.random.SeedSequence = 0,
    Q: Array | None = None,
    R: Array | None = None,
    params: DPWParams | None = None,
    hold: bool = MESSAGE_HOLD,
    hold_action: bool | None = None,
    on_init: Callable[[GaussianMixtureBelief], None] | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
    on_symbol: Callable[[SymbolDecoding], None] | None = None,
) -> MessageResult:
    """Run one closed-loop message episode in ``world`` (which must fly ``message``) and record it.

    The random streams are those of :func:`~fg_motioncomm.running.closed_loop.run_closed_loop`
    (world reset ``(0, 0)``, world step ``k`` ``(0, k + 1)``, policy ``(1,)``), so a one-symbol
    message flown moving (``hold_action=False``) is the single-class episode of ``R n`` steps, bit
    for bit.

    Parameters
    ----------
    codebook : Codebook
    world : World
        Built for the message (:func:`~fg_motioncomm.running.world.make_world` with ``message``).
    policy : Policy or str
    message : sequence of int
        Class index per symbol.
    decoder : DecoderSpec or str, optional
        How every symbol is decoded (:class:`MessageReceiver`); recorded in the log.
    estimator : {"isam2", "ekf"}, optional
        Overrides the decoder's estimator.
    executions_per_symbol : int
        ``R``.
    seed, Q, R, params, on_init, on_step
        As for ``run_closed_loop``.
    hold : bool
        The receiver holds still through the whole message (:class:`MessageReceiver`; the
        world's ``hold``); recorded as ``schedule.hold``.
    hold_action : bool, optional
        The planner may choose to hold at any step (:class:`MessageReceiver`); the steps it held
        are recorded as ``schedule.held``. Only for a policy given by name. ``None`` (default):
        :func:`default_hold_action` (on for ``"mcts"`` and ``"greedy"`` unless ``hold``).
    on_symbol : callable, optional
        Called with each :class:`SymbolDecoding` as soon as the symbol is closed, and again when an
        erased symbol is decided later (then its decision's ``step`` exceeds its ``steps``).

    Returns
    -------
    MessageResult

    Raises
    ------
    InputError
        An empty message, a class index outside the codebook, a bad ``R``, decoder or estimator.
    """
    from fg_motioncomm.running.closed_loop import fly, seed_sequence

    msg = tuple(int(c) for c in message)
    if not msg or not all(0 <= c < codebook.M for c in msg):
        raise InputError(f"message: expected class indices in 0..{codebook.M - 1}, got {list(message)}")
    R_exec = check_executions_per_symbol(executions_per_symbol)
    Q = np.asarray(world.Q if Q is None else Q, dtype=float)
    R = np.asarray(world.R if R is None else R, dtype=float)
    Q_hold = getattr(world, "Q_hold", None)
    if hold_action is None:
        hold_action = default_hold_action(hold, (policy,))
    spec = resolve_decoder(decoder).with_estimator(estimator)
    if isinstance(policy, str):
        held_noise = hold_noise(Q_hold) if hold_action and not hold else None
        policy = make_receiver_policy(
            policy, codebook, world.camera, world.Q, world.R, params, held_noise, decoder=spec
        )
    rx = MessageReceiver(
        codebook, world.camera, rng=np.random.default_rng(seed_sequence(seed, 1)), decoder=spec,
        executions_per_symbol=R_exec, symbols=len(msg), policy=policy, Q=Q, R=R, Q_hold=Q_hold, hold=hold,
        hold_action=hold_action,
    )  # fmt: skip
    seen: list[Decision | None] = []  # the symbols' decisions as last reported

    def report_symbols() -> None:
        if on_symbol is not None:
            for j, d in enumerate(seen):  # erased symbols decided by this step's views
                if rx.symbols[j].decision is not d:
                    on_symbol(rx.symbols[j])
            if len(rx.symbols) > len(seen):
                on_symbol(rx.symbols[-1])
        seen[:] = [s.decision for s in rx.symbols]

    K = len(msg) * R_exec * codebook.n
    flight = fly(rx, world, codebook, Q, R, K, seed, on_init, on_step, report_symbols)
    names = codebook.class_names
    held_steps = tuple(i for i, r in enumerate(flight.steps) if r.plan.hold)
    log = flight.log(
        truth_class=names[msg[0]],
        truth_states=np.array(flight.states),
        schedule=Schedule(R_exec, len(msg), hold=bool(hold), held=() if hold else held_steps),
        truth_message=tuple(names[c] for c in msg),
        decoder=spec.to_dict(),
        planner=planner_record(policy, rx.hold_action, rx.hold),
    )
    beliefs, records = flight.beliefs, flight.steps
    return MessageResult(log, msg, list(rx.symbols), beliefs, records, policy.name, rx.estimator, rx.restarts, spec)


def message_episode(
    codebook: Codebook,
    message: Sequence[int],
    *,
    world: str = "model",
    policy: str = "mcts",
    decoder: DecoderSpec | str | None = None,
    estimator: str | None = None,
    executions_per_symbol: int = 1,
    seed: int | np.random.SeedSequence = 0,
    camera: Camera | None = None,
    **options: object,
) -> MessageResult:
    """One closed-loop message episode assembled from names (the message twin of ``run_episode``).

    Parameters
    ----------
    codebook : Codebook
    message : sequence of int
        Class index per symbol.
    world : {"model", "physics"}
    policy : {"mcts", "greedy", "random", "stay"}
    decoder : DecoderSpec or str, optional
    estimator : {"isam2", "ekf"}, optional
    executions_per_symbol : int
    seed : int or SeedSequence
    camera : Camera, optional
    **options
        ``params``, ``hold``, ``hold_action``, ``on_init``, ``on_step``, ``on_symbol`` of
        :func:`run_message`.

    Raises
    ------
    InputError
        An unknown name, a bad message or ``R``, a codebook the world cannot fly.
    """
    from fg_motioncomm.running.world import make_world

    msg = tuple(int(c) for c in message)
    if not msg or not all(0 <= c < codebook.M for c in msg):
        raise InputError(f"message: expected class indices in 0..{codebook.M - 1}, got {list(message)}")
    R_exec = check_executions_per_symbol(executions_per_symbol)
    w = make_world(world, codebook, msg[0], camera=camera, message=msg, steps_per_symbol=R_exec * codebook.n)
    return run_message(
        codebook, w, policy, msg, decoder=decoder, estimator=estimator, executions_per_symbol=R_exec, seed=seed,
        **options,
    )  # type: ignore[arg-type]  # fmt: skip


# ----------------------------------------------------------------------------- replay


def replay_message(
    log: EpisodeLog,
    estimator: str | None = None,
    *,
    decoder: DecoderSpec | str | None = None,
    prior: GaussianMixtureBelief | None = None,
    on_step: Callable[[GaussianMixtureBelief], None] | None = None,
) -> tuple[list[SymbolDecoding], list[GaussianMixtureBelief], list[float], tuple[tuple[int, int, str], ...]]:
    """Decode a message log (one with ``schedule``) symbol by symbol, as the closed loop did.

    Parameters
    ----------
    log : EpisodeLog
    estimator : {"isam2", "ekf"}, optional
        Overrides the decoder's estimator.
    decoder : DecoderSpec or str, optional
        Default: the spec the log records, else the ``default`` preset.
    prior : GaussianMixtureBelief, optional
        Start from this belief instead of the decoder's start.
    on_step : callable, optional
        Called with every global belief, ``k = 0 .. K``.

    Returns
    -------
    symbols : list of SymbolDecoding
        Closed symbols (the last may be partial when the log stops inside it; it is then closed
        with the steps it has).
    beliefs : list of GaussianMixtureBelief
        After 0, 1, ..., K global steps.
    step_seconds : list of float
    restarts : tuple of (step, hypothesis, message)
    """
    if log.schedule is None:
        raise InputError("schedule: the log is not a message (no schedule)")
    from fg_motioncomm.estimators.decoder import log_decoder
    from fg_motioncomm.estimators.factory import start_belief

    spec = (resolve_decoder(decoder) if decoder is not None else log_decoder(log) or DEFAULT_DECODER)
    spec = spec.with_estimator(estimator)
    start = start_belief(log, spec.start) if prior is None else prior
    rx = MessageReceiver(
        log.codebook, log.camera, rng=0, decoder=spec, executions_per_symbol=log.schedule.executions_per_symbol,
        symbols=log.schedule.symbols, policy=None, prior=start, Q=log.Q, R=log.R, Q_hold=log.Q_hold,
        hold=log.schedule.hold,
    )  # fmt: skip
    beliefs = [rx.belief]
    if on_step is not None:
        on_step(rx.belief)
    seconds = []
    for k, (u, z) in enumerate(zip(log.controls, log.observations, strict=True)):
        b = rx.step(u, z, hold=log.schedule.is_held(k))
        beliefs.append(b)
        seconds.append(rx.last_step_seconds)
        if on_step is not None:
            on_step(b)
    symbols = list(rx.symbols)
    if not rx.done and rx.k > len(symbols) * rx.steps_per_symbol:  # stopped inside a symbol
        cur = rx._rx
        symbols.append(SymbolDecoding(len(symbols), rx._first_step, cur.k, cur.belief.weights.copy(), rx.decision))
    return symbols, beliefs, seconds, rx.restarts
