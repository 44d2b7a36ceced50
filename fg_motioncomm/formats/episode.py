"""Episode logs (``fgmc-episode/1``): a recorded run that any estimator can replay.

A log holds what an estimator may use (codebook, camera, noise, an optional prior, the
initialisation observations, the controls ``u_k`` and the observations ``z_{k+1}`` taken after
them, Sec. II-B) and, optionally, the ground truth, which no estimator reads. The layout is the
one of ``CONVENTIONS.md``; :func:`episode_from_dict` refuses anything else with one line that
names the field and the value (``steps[3].z: [700.0, 10.0] is outside the 640 x 480 image``).

Readings of points the spec leaves open, chosen here:

- ``truth.states`` has ``K + 1`` rows for ``K`` steps: the joint state at the start of the episode
  (k = 0, the state the prior describes) and after every step.
- ``truth`` needs ``class``; ``states`` may be left out (a real recording knows the message sent but
  not the receiver's exact poses).
- ``schedule`` (optional, a symbol stream: ``{"executions_per_symbol": R, "symbols": L}``) says
  that the steps fly ``L`` symbols of ``R`` executions (``R n`` steps) each, the first symbol
  being the class of the stationary execution (``docs/messages.md``); at most ``L R n`` steps
  (a recording may stop early). ``truth.message`` (optional, needs ``schedule``) lists the ``L``
  classes sent; ``truth.class`` is then its first. Logs without them are single-class episodes.
  ``schedule.hold`` (optional boolean, default ``false``): the receiver held still, with no
  control, through every step of the message (``docs/messages.md``); its
  estimators predicted those steps with the hold's noise (``noise.Q_hold``, or exactly).
  ``schedule.held`` (optional list of step indices, increasing; not with ``hold``): the steps at
  which the receiver's planner chose to hold (zero control, predicted with the hold's noise).
  ``schedule.code_rate`` (optional number in [1/8, 1)): the symbols are a text coded at that rate
  (``formats.text_code``; ``L`` must be a coded text's length for the codebook's classes).
- ``noise.Q_hold`` (optional, ``{"walk": [[6x6]], "jitter": [[6x6]]}``, rad^2 and m^2) says how the
  receiver moved while it held during the stationary execution: a random walk of ``walk`` per
  period on ``(omega, t)`` and an independent pose error ``jitter`` at each capture: a hovering
  robot is not fixed (``docs/initialisation.md``). Without it the receiver held exactly, the
  paper's assumption (``init_observations`` "taken at the starting pose").
- ``decoder`` (optional, a ``fgmc-decoder/1`` object) is the decoder the run decoded with; a
  replay decodes with it unless told another, and without it with the ``default`` preset. Its
  fields are checked where it is read (``estimators.decoder``), here only its ``format``.
  ``planner`` (optional object) records the policy and its settings for the reader.
- Unknown keys are refused at every level, so that a misspelt optional key cannot silently change
  what the log means; ``null`` is not accepted in place of an optional object.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.codebook import Codebook, codebook_from_dict
from fg_motioncomm.formats.jsonio import (
    check_format,
    check_keys,
    check_spd,
    class_map,
    expect_list,
    expect_object,
    finite_array,
    finite_number,
    join_list,
    load_validated,
    positive_int,
    read_only,
    short_repr,
    write_json_atomic,
)
from fg_motioncomm.formats.text_code import MIN_CODE_RATE, bytes_for_symbols
from fg_motioncomm.geometry import Array
from fg_motioncomm.models.camera import Camera

EPISODE_FORMAT = "fgmc-episode/1"
#: The ``format`` of the ``decoder`` object a log records (read by ``estimators.decoder``).
DECODER_FORMAT = "fgmc-decoder/1"
STATE_DIM = 9
CONTROL_DIM = 6


def _check_pixel(z: Array, camera: Camera, field: str) -> None:
    """``z`` = (u, v) must lie inside the image: ``0 <= u < width``, ``0 <= v < height``."""
    u, v = float(z[0]), float(z[1])
    if not (0.0 <= u < camera.width and 0.0 <= v < camera.height):
        raise InputError(f"{field}: {short_repr(z)} is outside the {camera.width} x {camera.height} image")


def _pixel_or_none(value: Any, field: str) -> Array | None:
    """An observation entry: ``None`` or 2 finite numbers (read-only array)."""
    if value is None:
        return None
    return read_only(finite_array(value, field, (2,), what="null or [u, v] finite numbers (px)"))


@dataclass(frozen=True)
class Schedule:
    """How the steps of a log fly a symbol stream (the optional ``schedule`` of ``fgmc-episode/1``).

    Parameters
    ----------
    executions_per_symbol : int
        ``R >= 1``: executions of each symbol's class (``R n`` steps).
    symbols : int
        ``L >= 1``: symbols of the message.
    hold : bool
        The receiver held still through every step (no control).
    held : tuple of int
        The steps (indices into ``steps``, increasing) at which the receiver held still because
        its planner chose to (a hold action, ``docs/planners.md``); empty with ``hold``, which
        says it of every step.
    code_rate : float or None
        The symbols are a text coded at this rate, ``1/8 <= code_rate < 1``
        (:mod:`~fg_motioncomm.formats.text_code`); ``None``: not a coded text.
    """

    executions_per_symbol: int
    symbols: int
    hold: bool = False
    held: tuple[int, ...] = ()
    code_rate: float | None = None

    def __post_init__(self) -> None:
        for name in ("executions_per_symbol", "symbols"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                raise InputError(f"schedule.{name}: expected a positive integer, got {short_repr(value)}")
        if not isinstance(self.hold, bool | np.bool_):
            raise InputError(f"schedule.hold: expected true or false, got {short_repr(self.hold)}")
        held = self.held
        if not isinstance(held, list | tuple) or not all(
            isinstance(k, int | np.integer) and not isinstance(k, bool) and k >= 0 for k in held
        ):
            raise InputError(f"schedule.held: expected a list of step indices (integers >= 0), got {short_repr(held)}")
        held = tuple(int(k) for k in held)
        for i in range(1, len(held)):
            if held[i] <= held[i - 1]:
                raise InputError(f"schedule.held[{i}]: {held[i]} does not come after {held[i - 1]} (increasing steps)")
        if held and self.hold:
            raise InputError("schedule.held: given with schedule.hold true, which already says every step was held")
        object.__setattr__(self, "held", held)
        rate = self.code_rate
        if rate is not None:
            if isinstance(rate, bool) or not isinstance(rate, int | float | np.number) or not MIN_CODE_RATE <= rate < 1:
                raise InputError(f"schedule.code_rate: expected a number in [1/8, 1), got {short_repr(rate)}")
            object.__setattr__(self, "code_rate", float(rate))

    def is_held(self, k: int) -> bool:
        """Whether the receiver held still at step ``k`` (index into ``steps``)."""
        return bool(self.hold) or int(k) in self.held

    def steps_per_symbol(self, n: int) -> int:
        """``R n``: steps per symbol for a codebook with ``n + 1`` waypoints per class."""
        return int(self.executions_per_symbol) * int(n)

    def to_dict(self) -> dict[str, int | bool | float | list[int]]:
        """The ``schedule`` object of the log (``hold`` only when true, ``held`` and ``code_rate`` only when given).

        Older logs therefore read the same.
        """
        d: dict[str, int | bool | float | list[int]] = {
            "executions_per_symbol": int(self.executions_per_symbol),
            "symbols": int(self.symbols),
        }
        if self.hold:
            d["hold"] = True
        if self.held:
            d["held"] = list(self.held)
        if self.code_rate is not None:
            d["code_rate"] = float(self.code_rate)
        return d


@dataclass(frozen=True, eq=False)
class EpisodeLog:
    """One recorded episode, validated.

    Parameters
    ----------
    codebook : Codebook
        The codebook the sender draws from.
    camera : Camera
        The receiver's camera.
    Q : ndarray, shape (9, 9)
        Process noise on ``s = (omega, t, x)`` (rad^2, m^2), symmetric positive definite.
    R : ndarray, shape (2, 2)
        Observation noise (px^2), symmetric positive definite.
    prior : GaussianMixtureBelief or None
        Belief at k = 0, one hypothesis per codebook class in the codebook's order. ``None``: the
        estimator initialises itself from ``init_observations``.
    init_observations : tuple of (ndarray, shape (2,), or None), or None
        The ``n + 1`` pixels of the stationary initial execution (``None`` = not seen).
    controls : ndarray, shape (K, 6)
        ``u_k = (u_rot, u_trans)`` per step, body axes (rad, m).
    observations : tuple of (ndarray, shape (2,), or None)
        ``K`` entries: ``z_{k+1}``, taken after ``u_k`` was applied (px), ``None`` if not seen.
    truth_class : str or None
        The class actually sent (never read by an estimator).
    truth_states : ndarray, shape (K + 1, 9), or None
        True joint state at k = 0 and after each step (needs ``truth_class``).
    schedule : Schedule or None
        The steps fly a symbol stream (``None``: one class, repeated).
    truth_message : tuple of str, or None
        The classes sent, one per symbol (needs ``schedule`` and ``truth_class == truth_message[0]``).
    Q_hold : ndarray, shape (2, 6, 6), or None
        ``(walk, jitter)``: the receiver's pose drift per period and its pose error at each capture
        during the stationary execution (rad^2, m^2), each symmetric positive semi-definite;
        ``None``: it held exactly.
    decoder : dict or None
        The ``fgmc-decoder/1`` object the run decoded with (``None``: not recorded; a replay
        then uses the ``default`` preset). Kept as the object: the estimators' layer reads it
        (:func:`~fg_motioncomm.estimators.decoder.decoder_from_dict`).
    planner : dict or None
        The policy and its settings (``{"policy": "mcts", "iterations": 400, ...}``), for the
        reader; no estimator reads it.

    Raises
    ------
    InputError
        A rule of ``fgmc-episode/1`` broken; the message names the field as it appears in the file.
    """

    codebook: Codebook
    camera: Camera
    Q: Array
    R: Array
    prior: GaussianMixtureBelief | None
    init_observations: tuple[Array | None, ...] | None
    controls: Array
    observations: tuple[Array | None, ...]
    truth_class: str | None = None
    truth_states: Array | None = None
    schedule: Schedule | None = None
    truth_message: tuple[str, ...] | None = None
    Q_hold: Array | None = None
    decoder: dict[str, Any] | None = None
    planner: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        cb, cam = self.codebook, self.camera
        if not isinstance(cb, Codebook):
            raise InputError(f"codebook: expected a Codebook, got {type(cb).__name__}")
        if not isinstance(cam, Camera):
            raise InputError(f"camera: expected a Camera, got {type(cam).__name__}")
        Q = finite_array(self.Q, "noise.Q", (STATE_DIM, STATE_DIM))
        check_spd(Q, "noise.Q")
        R = finite_array(self.R, "noise.R", (2, 2))
        check_spd(R, "noise.R")
        object.__setattr__(self, "Q", read_only(Q))
        object.__setattr__(self, "R", read_only(R))
        if self.Q_hold is not None:
            object.__setattr__(self, "Q_hold", read_only(check_hold(self.Q_hold, "noise.Q_hold")))
        for key in ("decoder", "planner"):
            value = getattr(self, key)
            if value is not None:
                expect_object(value, key)
        if self.decoder is not None and self.decoder.get("format") != DECODER_FORMAT:
            fmt = short_repr(self.decoder.get("format"))
            raise InputError(f"decoder.format: expected {DECODER_FORMAT!r}, got {fmt}")

        if self.prior is None and self.init_observations is None:
            raise InputError("episode: needs a prior or init_observations, has neither")
        if self.prior is not None:
            self._check_prior(self.prior)
        if self.init_observations is not None:
            obs = tuple(self.init_observations)
            if len(obs) != cb.n + 1:
                raise InputError(
                    f"init_observations: expected {cb.n + 1} entries (one per waypoint of codebook "
                    f"{cb.name!r}), got {len(obs)}"
                )
            obs = tuple(_pixel_or_none(z, f"init_observations[{j}]") for j, z in enumerate(obs))
            for j, z in enumerate(obs):
                if z is not None:
                    _check_pixel(z, cam, f"init_observations[{j}]")
            object.__setattr__(self, "init_observations", obs)

        rows = self.controls.tolist() if isinstance(self.controls, np.ndarray) else self.controls
        if isinstance(rows, list | tuple):  # name the step at fault, as in the file
            for k, u in enumerate(rows):
                finite_array(u, f"steps[{k}].u", (CONTROL_DIM,))
        U = finite_array(self.controls, "steps.u", (None, CONTROL_DIM))
        K = U.shape[0]
        object.__setattr__(self, "controls", read_only(U))
        zs = tuple(self.observations)
        if len(zs) != K:
            raise InputError(f"steps: expected one observation per control ({K}), got {len(zs)}")
        zs = tuple(_pixel_or_none(z, f"steps[{k}].z") for k, z in enumerate(zs))
        for k, z in enumerate(zs):
            if z is not None:
                _check_pixel(z, cam, f"steps[{k}].z")
        object.__setattr__(self, "observations", zs)

        if self.truth_class is not None and self.truth_class not in cb.class_names:
            raise InputError(
                f"truth.class: {short_repr(self.truth_class)} is not a class of codebook {cb.name!r} "
                f"({join_list(cb.class_names)})"
            )
        if self.truth_states is not None:
            if self.truth_class is None:
                raise InputError("truth: states given without a class")
            # K + 1 rows: the state at k = 0 (start of the episode) and after each of the K steps
            rows = self.truth_states.tolist() if isinstance(self.truth_states, np.ndarray) else self.truth_states
            rows = expect_list(rows, "truth.states", what="states [9 numbers]")
            if len(rows) != K + 1:
                raise InputError(
                    f"truth.states: expected {K + 1} rows (k = 0 and after each of the {K} steps), got {len(rows)}"
                )
            S = finite_array(rows, "truth.states", (K + 1, STATE_DIM))
            object.__setattr__(self, "truth_states", read_only(S))
        self._check_message(K)

    def _check_message(self, K: int) -> None:
        cb, sched = self.codebook, self.schedule
        if sched is not None:
            if not isinstance(sched, Schedule):
                raise InputError(f"schedule: expected a Schedule, got {type(sched).__name__}")
            if K > sched.symbols * sched.steps_per_symbol(cb.n):
                raise InputError(
                    f"steps: {K} steps are more than the schedule's {sched.symbols} symbols x "
                    f"{sched.steps_per_symbol(cb.n)} steps"
                )
            if sched.code_rate is not None:
                try:
                    bytes_for_symbols(sched.symbols, cb.M, sched.code_rate)
                except InputError as err:
                    raise InputError(f"schedule.code_rate: {err}") from None
            for i, k in enumerate(sched.held):
                if k >= K:
                    raise InputError(f"schedule.held[{i}]: step {k} is not in the log (steps 0..{K - 1})")
                if np.any(self.controls[k] != 0.0):
                    u = short_repr(self.controls[k].tolist())
                    raise InputError(f"schedule.held[{i}]: step {k} has a control {u}; a held step has none")
        if self.truth_message is None:
            return
        if sched is None:
            raise InputError("truth.message: given without a schedule")
        msg = tuple(self.truth_message)
        if len(msg) != sched.symbols:
            raise InputError(f"truth.message: expected {sched.symbols} classes (schedule.symbols), got {len(msg)}")
        for i, c in enumerate(msg):
            if c not in cb.class_names:
                raise InputError(
                    f"truth.message[{i}]: {short_repr(c)} is not a class of codebook {cb.name!r} "
                    f"({join_list(cb.class_names)})"
                )
        if self.truth_class != msg[0]:
            raise InputError(f"truth.class: {short_repr(self.truth_class)} is not the message's first class {msg[0]!r}")
        object.__setattr__(self, "truth_message", msg)

    def _check_prior(self, prior: GaussianMixtureBelief) -> None:
        cb = self.codebook
        if not isinstance(prior, GaussianMixtureBelief):
            raise InputError(f"prior: expected a GaussianMixtureBelief, got {type(prior).__name__}")
        if prior.n_hypotheses != cb.M:
            raise InputError(
                f"prior: expected {cb.M} hypotheses (classes {join_list(cb.class_names)}), got {prior.n_hypotheses}"
            )
        if prior.k != 0:
            raise InputError(f"prior: expected the belief at k = 0, got k = {prior.k}")
        for m, c in enumerate(cb.class_names):
            finite_array(prior.mean[m], f"prior.mean.{c}", (STATE_DIM,))
            check_spd(finite_array(prior.cov[m], f"prior.cov.{c}", (STATE_DIM, STATE_DIM)), f"prior.cov.{c}")

    @property
    def K(self) -> int:
        """Number of steps."""
        return int(self.controls.shape[0])


# ----------------------------------------------------------------------------- dict <-> log


def _camera_from_dict(value: Any) -> Camera:
    d = expect_object(value, "camera")
    check_keys(d, "camera", ("width", "height", "K", "R_cb", "t_cb"))
    width = positive_int(d["width"], "camera.width")
    height = positive_int(d["height"], "camera.height")
    K = finite_array(d["K"], "camera.K", (3, 3))
    R_cb = finite_array(d["R_cb"], "camera.R_cb", (3, 3))
    t_cb = finite_array(d["t_cb"], "camera.t_cb", (3,))
    try:
        return Camera(K=K, R_cb=R_cb, t_cb=t_cb, width=width, height=height)
    except InputError:
        raise
    except ValueError as err:  # Camera's own checks; their messages start with camera.<field>
        raise InputError(str(err).splitlines()[0]) from None


def _per_class(value: Any, field: str, codebook: Codebook) -> dict[str, Any]:
    """A ``{class: value}`` object whose keys are exactly the codebook's classes."""
    names = codebook.class_names
    return class_map(value, field, names, f"codebook {codebook.name!r} has {join_list(names)}")


def _prior_from_dict(value: Any, codebook: Codebook) -> GaussianMixtureBelief:
    d = expect_object(value, "prior")
    check_keys(d, "prior", ("mean", "cov", "weights"))
    means = _per_class(d["mean"], "prior.mean", codebook)
    covs = _per_class(d["cov"], "prior.cov", codebook)
    weights = _per_class(d["weights"], "prior.weights", codebook)
    mean = np.stack([finite_array(means[c], f"prior.mean.{c}", (STATE_DIM,)) for c in codebook.class_names])
    cov = []
    for c in codebook.class_names:
        P = finite_array(covs[c], f"prior.cov.{c}", (STATE_DIM, STATE_DIM))
        check_spd(P, f"prior.cov.{c}")
        cov.append(P)
    w = []
    for c in codebook.class_names:
        x = finite_number(weights[c], f"prior.weights.{c}")
        if x < 0:
            raise InputError(f"prior.weights.{c}: expected a non-negative number, got {short_repr(weights[c])}")
        w.append(x)
    if not sum(w) > 0:
        raise InputError(f"prior.weights: expected a positive sum, got {short_repr(weights)}")
    return GaussianMixtureBelief.from_weights(mean, np.stack(cov), w)


def episode_from_dict(d: Any) -> EpisodeLog:
    """Validate a parsed ``fgmc-episode/1`` object and build the :class:`EpisodeLog`.

    Raises
    ------
    InputError
        One line naming the field and the value, e.g.
        ``truth.class: 'square' is not a class of codebook 'paper-ellipses' (wide, narrow, tilted)``.
    """
    d = expect_object(d, "episode")
    check_format(d, "episode", EPISODE_FORMAT)
    check_keys(
        d,
        "episode",
        ("format", "codebook", "camera", "noise", "steps"),
        ("prior", "init_observations", "truth", "schedule", "decoder", "planner"),
    )
    codebook = codebook_from_dict(d["codebook"], "codebook")
    camera = _camera_from_dict(d["camera"])
    noise = expect_object(d["noise"], "noise")
    check_keys(noise, "noise", ("Q", "R"), ("Q_hold",))
    Q = finite_array(noise["Q"], "noise.Q", (STATE_DIM, STATE_DIM))
    R = finite_array(noise["R"], "noise.R", (2, 2))
    check_spd(Q, "noise.Q")
    check_spd(R, "noise.R")
    Q_hold = check_hold(noise["Q_hold"], "noise.Q_hold") if "Q_hold" in noise else None

    prior = _prior_from_dict(d["prior"], codebook) if "prior" in d else None
    init_obs = None
    if "init_observations" in d:
        entries = expect_list(d["init_observations"], "init_observations", what="null or [u, v] entries")
        init_obs = tuple(_pixel_or_none(z, f"init_observations[{j}]") for j, z in enumerate(entries))

    steps = expect_list(d["steps"], "steps", what="steps {u, z}")
    controls, observations = [], []
    for k, step in enumerate(steps):
        step = expect_object(step, f"steps[{k}]")
        check_keys(step, f"steps[{k}]", ("u", "z"))
        controls.append(finite_array(step["u"], f"steps[{k}].u", (CONTROL_DIM,)))
        observations.append(_pixel_or_none(step["z"], f"steps[{k}].z"))
    U = np.stack(controls) if controls else np.zeros((0, CONTROL_DIM))

    schedule = None
    if "schedule" in d:
        sd = expect_object(d["schedule"], "schedule")
        check_keys(sd, "schedule", ("executions_per_symbol", "symbols"), ("hold", "held", "code_rate"))
        if "code_rate" in sd and sd["code_rate"] is None:
            raise InputError("schedule.code_rate: expected a number in [1/8, 1), got null")
        schedule = Schedule(
            positive_int(sd["executions_per_symbol"], "schedule.executions_per_symbol"),
            positive_int(sd["symbols"], "schedule.symbols"),
            sd.get("hold", False),
            sd.get("held", ()),
            sd.get("code_rate"),
        )

    truth_class = truth_states = truth_message = None
    if "truth" in d:
        truth = expect_object(d["truth"], "truth")
        check_keys(truth, "truth", ("class",), ("states", "message"))
        if not isinstance(truth["class"], str):
            raise InputError(f"truth.class: expected a class name, got {short_repr(truth['class'])}")
        truth_class = truth["class"]
        if "states" in truth:
            truth_states = truth["states"]  # checked against the number of steps by EpisodeLog
        if "message" in truth:
            entries = expect_list(truth["message"], "truth.message", what="class names")
            for i, c in enumerate(entries):
                if not isinstance(c, str):
                    raise InputError(f"truth.message[{i}]: expected a class name, got {short_repr(c)}")
            truth_message = tuple(entries)

    return EpisodeLog(
        codebook=codebook,
        camera=camera,
        Q=Q,
        R=R,
        prior=prior,
        init_observations=init_obs,
        controls=U,
        observations=tuple(observations),
        truth_class=truth_class,
        truth_states=truth_states,
        schedule=schedule,
        truth_message=truth_message,
        Q_hold=Q_hold,
        decoder=expect_object(d["decoder"], "decoder") if "decoder" in d else None,
        planner=expect_object(d["planner"], "planner") if "planner" in d else None,
    )


def check_hold(value: Any, field: str) -> Array:
    """Receiver hold noise ``(walk, jitter)``, shape (2, 6, 6): each finite, symmetric, positive semi-definite.

    ``value`` is ``{"walk": [[6x6]], "jitter": [[6x6]]}`` as in a log, or an array (2, 6, 6).
    """
    if isinstance(value, dict):
        check_keys(value, field, ("walk", "jitter"))
        parts = [finite_array(value[k], f"{field}.{k}", (6, 6)) for k in ("walk", "jitter")]
    else:
        H = finite_array(value, field, (2, 6, 6))
        parts = [H[0], H[1]]
    for k, M in zip(("walk", "jitter"), parts, strict=True):
        if not np.allclose(M, M.T, rtol=1e-9, atol=1e-12):
            raise InputError(f"{field}.{k}: must be symmetric")
        low = float(np.linalg.eigvalsh(M)[0])
        if low < -1e-12 * max(1.0, float(np.abs(M).max())):
            raise InputError(f"{field}.{k}: must be positive semi-definite, smallest eigenvalue {low:.3g}")
    return np.stack(parts)


def _pixel_to_json(z: Array | None) -> list[float] | None:
    return None if z is None else [float(v) for v in z]


def episode_to_dict(log: EpisodeLog) -> dict[str, Any]:
    """The ``fgmc-episode/1`` object of a log (plain lists and floats).

    ``prior``, ``init_observations`` and ``truth`` are left out when ``None``; ``truth.states`` is
    left out when ``truth_states`` is ``None``.
    """
    cb = log.codebook
    d: dict[str, Any] = {
        "format": EPISODE_FORMAT,
        "codebook": cb.to_dict(),
        "camera": log.camera.to_dict(),
        "noise": {"Q": log.Q.tolist(), "R": log.R.tolist()},
    }
    if log.Q_hold is not None:
        d["noise"]["Q_hold"] = {"walk": log.Q_hold[0].tolist(), "jitter": log.Q_hold[1].tolist()}
    if log.prior is not None:
        w = log.prior.weights
        d["prior"] = {
            "mean": {c: log.prior.mean[m].tolist() for m, c in enumerate(cb.class_names)},
            "cov": {c: log.prior.cov[m].tolist() for m, c in enumerate(cb.class_names)},
            "weights": {c: float(w[m]) for m, c in enumerate(cb.class_names)},
        }
    if log.init_observations is not None:
        d["init_observations"] = [_pixel_to_json(z) for z in log.init_observations]
    if log.schedule is not None:
        d["schedule"] = log.schedule.to_dict()
    d["steps"] = [
        {"u": u.tolist(), "z": _pixel_to_json(z)} for u, z in zip(log.controls, log.observations, strict=True)
    ]
    if log.truth_class is not None:
        truth: dict[str, Any] = {"class": log.truth_class}
        if log.truth_states is not None:
            truth["states"] = log.truth_states.tolist()
        if log.truth_message is not None:
            truth["message"] = list(log.truth_message)
        d["truth"] = truth
    if log.decoder is not None:
        d["decoder"] = log.decoder
    if log.planner is not None:
        d["planner"] = log.planner
    return d


def load_episode(path: str | os.PathLike[str]) -> EpisodeLog:
    """Read and validate an episode log.

    Raises
    ------
    InputError
        One line: ``<path>: <field>: <problem>``.
    """
    return load_validated(path, episode_from_dict)


def save_episode(log: EpisodeLog, path: str | os.PathLike[str]) -> None:
    """Write ``log`` as a ``fgmc-episode/1`` file, atomically (parent directories created)."""
    write_json_atomic(path, episode_to_dict(log))
