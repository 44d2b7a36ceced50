"""Messages: symbol streams decoded symbol by symbol, carrying the pose across (``docs/messages.md``).

A *message* is a sequence of codebook classes (symbols). After one stationary execution (the
initialisation of Sec. IV, flown with the first symbol's class) the sender flies every symbol for
``R`` executions (``S = R n`` steps); the first step of each later symbol goes from the finished
class's ``w[n]`` through the shared first waypoint ``w[0]`` to the new class's ``w[1]``
(:func:`~fg_motioncomm.models.sender.message_via`).

The receiver (:class:`~fg_motioncomm.running.receiver.Receiver` with ``symbols``) decodes one
symbol at a time and, at each symbol boundary, turns the finished symbol's belief into the next
symbol's prior (:mod:`~fg_motioncomm.running.boundary`: shift every sender to the shared first
waypoint, collapse to a few pose modes, re-expand over the classes). The estimator is rebuilt
from that prior (for iSAM2: new graphs started from the belief, as a restart does; the EKF just
takes the belief). The planner keeps planning on the current belief.

**Decision rule per symbol.** A symbol is decided at its end, from all its views: it is *decided*
when its most probable class's probability exceeds the threshold at its last step, and the
decision's step is the first of the unbroken run of steps (``0 .. S``; 0 is its prior) up to the
end in which that class did (the single-class rule, :attr:`Receiver.decision`,
:func:`~fg_motioncomm.metrics.final_decision`). A symbol above the threshold at no step, or whose
probability fell back below it before the end, is an *erasure* at its end (which the views after
it may still decide, ``lookback``). The sender cannot know when the receiver decided, so every
symbol is flown for its full ``R`` executions regardless, and waiting for its end costs no time.

**Text.** :func:`~fg_motioncomm.formats.text_code.text_to_symbols` sends the UTF-8 bytes of a
text uncoded, each byte as :func:`~fg_motioncomm.formats.text_code.digits_per_byte` base-``C``
digits, most significant first, digit ``d`` being the ``d``-th class of the codebook; the
receiver is told the number of symbols (no header, no checksum). ``fgmc send`` codes the text by
default (:mod:`fg_motioncomm.formats.text_code`: blocks with parity
symbols, decoded from every symbol's class probabilities).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.decoder import DEFAULT_DECODER, DecoderSpec, resolve_decoder
from fg_motioncomm.formats.codebook import Codebook
from fg_motioncomm.formats.episode import EpisodeLog, Schedule
from fg_motioncomm.formats.jsonio import join_list, short_repr
from fg_motioncomm.geometry import Array
from fg_motioncomm.metrics import Decision
from fg_motioncomm.models.camera import Camera
from fg_motioncomm.planners.base import Policy
from fg_motioncomm.running.boundary import SymbolDecoding
from fg_motioncomm.running.receiver import Receiver, check_executions_per_symbol, default_hold_action
from fg_motioncomm.running.symbol import hold_noise, make_receiver_policy, planner_record
from fg_motioncomm.scenario import MESSAGE_HOLD

if TYPE_CHECKING:
    from fg_motioncomm.planners import DPWParams
    from fg_motioncomm.running.closed_loop import StepRecord
    from fg_motioncomm.running.verdict import Verdict
    from fg_motioncomm.running.world import World

#: Seconds per step (one waypoint segment), for the bit rate.
STEP_SECONDS = 7.0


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
        How every symbol is decoded (:class:`~fg_motioncomm.running.receiver.Receiver`); recorded in the log.
    estimator : {"isam2", "ekf"}, optional
        Overrides the decoder's estimator.
    executions_per_symbol : int
        ``R``.
    seed, Q, R, params, on_init, on_step
        As for ``run_closed_loop``.
    hold : bool
        The receiver holds still through the whole message (:class:`~fg_motioncomm.running.receiver.Receiver`; the
        world's ``hold``); recorded as ``schedule.hold``.
    hold_action : bool, optional
        The planner may choose to hold at any step (:class:`~fg_motioncomm.running.receiver.Receiver`);
        the steps it held are recorded as ``schedule.held``. Only for a policy given by name. ``None`` (default):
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
    rx = Receiver(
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


def last_symbol_verdict(
    log: EpisodeLog,
    symbols: Sequence[SymbolDecoding],
    beliefs: Sequence[GaussianMixtureBelief],
    restarts: tuple[tuple[int, int, str], ...],
    threshold: float,
) -> Verdict:
    """A message's verdict line: its last symbol's, as a single-class episode of that symbol's steps.

    Parameters
    ----------
    log : EpisodeLog
        With ``schedule`` (and, for right or wrong, ``truth.message``).
    symbols : sequence of SymbolDecoding
        The closed symbols.
    beliefs : sequence of GaussianMixtureBelief
        After 0, 1, ..., K global steps.
    restarts : tuple of (step, hypothesis, message)
    threshold : float
    """
    import dataclasses

    from fg_motioncomm.running.verdict import episode_verdict

    last = log.truth_message[len(symbols) - 1] if log.truth_message is not None and symbols else log.truth_class
    first = symbols[-1].first_step if symbols else 0
    view = dataclasses.replace(
        log, controls=log.controls[first:], observations=log.observations[first:], truth_class=last,
        truth_states=None if log.truth_states is None else log.truth_states[first:], schedule=None,
        truth_message=None,
    )  # fmt: skip
    weights = np.array([b.weights for b in beliefs[first:]])
    return episode_verdict(view, weights, beliefs[first], beliefs[-1], restarts, threshold)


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
    from fg_motioncomm.estimators.decoder import decoder_for
    from fg_motioncomm.estimators.factory import start_belief

    spec = decoder_for(log, decoder, estimator)
    start = start_belief(log, spec.start) if prior is None else prior
    rx = Receiver(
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
