"""The symbol boundary of a message: how a finished symbol's belief becomes the next symbol's prior.

At each boundary the finished symbol's belief is turned into the next symbol's prior
(:func:`next_symbol_prior`):

1. **shift**: every component of class ``c`` has its sender at ``w_c[n]``; moving its sender mean
   by ``w[0] - w_c[n]`` (exact: the waypoints are known) makes every component describe the
   sender at the shared waypoint, where all classes pass;
2. **collapse**: components are merged by moment matching per pose mode (greedy, heaviest first,
   a component joins a mode when its Mahalanobis distance under the summed covariances is below
   :data:`MERGE_GATE`); at most ``max_modes`` modes are kept and modes below
   :data:`DROP_WEIGHT` are dropped;
3. **re-expand**: every mode is given every class, with its weight split equally, at ``k = 0``
   of the next symbol's schedule (sender at ``w[0]``, next step to ``w[1]``).

With ``lookback`` an erased symbol stays open to the evidence of the symbols after it
(:func:`lookback_prior`). :class:`SymbolDecoding` is what a symbol was decoded to.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief, normalize_log_weights
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.mixture import moment_match
from fg_motioncomm.estimators.settings import MessageSettings
from fg_motioncomm.geometry import Array
from fg_motioncomm.metrics import Decision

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


def symbol_events(symbols: Sequence[SymbolDecoding]) -> list[SymbolDecoding]:
    """The symbols in the order the receiver reported them: each at its end, a late decision again when it came.

    A symbol decided after its end (by later symbols' views, :class:`~fg_motioncomm.running.receiver.Receiver`'s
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


