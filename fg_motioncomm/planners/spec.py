"""The planner spec: how the receiver chooses its moves, as one named, recorded value (``fgmc-planner/1``).

A :class:`PlannerSpec` holds the search's settings (MCTS-DPW's Table I constants, its budget in
iterations and seconds) and how a message's receiver may hold still
(``hold_action``: the searches may choose to hold at any step; ``hold``: the receiver holds
through the whole message). The policy itself (``mcts``, ``greedy``, ``random``, ``stay``) is
chosen apart, since experiments compare policies under one spec. Every log records what its
planner did (``planner``).

Presets (:data:`PLANNER_PRESETS`):

- ``default``: the paper's widening constants and depth, with the root chosen by an ablation
  (``docs/planners.md``, "Choosing at the root"): exploration ``k_ucb = 1``, common random
  numbers at the root, the most visited action. The budget follows the action set
  (:meth:`~fg_motioncomm.planners.mcts_dpw.DPWParams.for_actions`: 400 iterations moving,
  :data:`~fg_motioncomm.planners.mcts_dpw.HOLD_ITERATIONS` where the search may hold), and a
  message's searches hold by choice (:data:`~fg_motioncomm.scenario.MESSAGE_HOLD_ACTION`).
- ``paper``: Table I and Sec. VI-B as the paper ran them: ``k_ucb = 10``, the best mean, no
  common random numbers, 400 iterations, moves only.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import Any

from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.jsonio import resolve_named, write_json_atomic
from fg_motioncomm.planners.mcts_dpw import DPWParams

#: The ``format`` of a planner object.
PLANNER_FORMAT = "fgmc-planner/1"
_PAPER = DPWParams()
#: The root of the ``default`` preset (``docs/planners.md``, "Choosing at the root").
DEFAULT_K_UCB, DEFAULT_FINAL, DEFAULT_CRN = 1.0, "visits", True


def _whole(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class PlannerSpec:
    """How the receiver plans (``fgmc-planner/1``).

    Parameters
    ----------
    name : str
        A label: the preset it was made from, or a name of the user's.
    iterations : int or None
        MCTS iterations per action, >= 1; ``None``: the default of the action set (400 moving,
        :data:`~fg_motioncomm.planners.mcts_dpw.HOLD_ITERATIONS` where the search may hold).
    max_time_s : float or None
        MCTS wall-clock budget per action (s, > 0); ``None``: the iterations decide.
    k_ucb, C, alpha, C_u, alpha_u, depth, final, crn
        MCTS-DPW's settings (eq. 28, Table I; the root's final rule and its common random
        numbers: :class:`~fg_motioncomm.planners.mcts_dpw.DPWParams`).
    hold_action : bool or None
        In a message, the searches (mcts, greedy) may choose at every step to hold still, and
        the receiver holds once the current symbol is decided; ``None``: the default
        (:data:`~fg_motioncomm.scenario.MESSAGE_HOLD_ACTION` with a search, unless ``hold``).
    hold : bool
        In a message, the receiver holds still through the whole message after the stationary
        execution (no planning).
    """

    name: str = "default"
    iterations: int | None = None
    max_time_s: float | None = None
    k_ucb: float = DEFAULT_K_UCB
    C: float = _PAPER.C
    alpha: float = _PAPER.alpha
    C_u: float = _PAPER.C_u
    alpha_u: float = _PAPER.alpha_u
    depth: int = _PAPER.depth
    final: str = DEFAULT_FINAL
    crn: bool = DEFAULT_CRN
    hold_action: bool | None = None
    hold: bool = False

    def __post_init__(self) -> None:
        """Refuse impossible settings (one line naming the field and the value)."""
        if not isinstance(self.name, str) or not self.name.strip():
            raise InputError(f"name: expected a non-empty string, got {self.name!r}")
        if self.iterations is not None and not (_whole(self.iterations) and self.iterations >= 1):
            raise InputError(f"iterations: expected a whole number >= 1 or null, got {self.iterations!r}")
        t = self.max_time_s
        if t is not None and not (_number(t) and t > 0):
            raise InputError(f"max_time_s: expected a positive number of seconds or null, got {t!r}")
        for key in ("k_ucb", "C", "alpha", "C_u", "alpha_u"):
            if not _number(getattr(self, key)):
                raise InputError(f"{key}: expected a number, got {getattr(self, key)!r}")
        if not _whole(self.depth):
            raise InputError(f"depth: expected a whole number >= 1, got {self.depth!r}")
        if not isinstance(self.crn, bool):
            raise InputError(f"crn: expected true or false, got {self.crn!r}")
        if self.hold_action is not None and not isinstance(self.hold_action, bool):
            raise InputError(f"hold_action: expected true, false or null, got {self.hold_action!r}")
        if not isinstance(self.hold, bool):
            raise InputError(f"hold: expected true or false, got {self.hold!r}")
        if self.hold and self.hold_action:
            raise InputError("hold_action: the receiver already holds through the whole message (hold); give one")
        try:
            self.dpw(False)
        except ValueError as err:
            raise InputError(str(err)) from None

    def dpw(self, hold_action: bool) -> DPWParams:
        """MCTS-DPW's settings for a search without (``False``) or with (``True``) the hold action."""
        base = DPWParams.for_actions(hold_action)
        return DPWParams(
            k_ucb=self.k_ucb, C=self.C, alpha=self.alpha, C_u=self.C_u, alpha_u=self.alpha_u, depth=self.depth,
            iterations=base.iterations if self.iterations is None else self.iterations, max_time_s=self.max_time_s,
            final=self.final, crn=self.crn,
        )  # fmt: skip

    def replace(self, **changes: Any) -> PlannerSpec:
        """A copy with ``changes`` (checked as a new spec)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The ``fgmc-planner/1`` object: every key."""
        return {"format": PLANNER_FORMAT, **dataclasses.asdict(self)}


#: The named presets: ``default`` and ``paper`` (Table I, moves only), every key spelled out.
PLANNER_PRESETS: dict[str, PlannerSpec] = {
    "default": PlannerSpec(),
    "paper": PlannerSpec(
        name="paper", k_ucb=_PAPER.k_ucb, C=_PAPER.C, alpha=_PAPER.alpha, C_u=_PAPER.C_u, alpha_u=_PAPER.alpha_u,
        depth=_PAPER.depth, final=_PAPER.final, crn=_PAPER.crn, iterations=_PAPER.iterations, hold_action=False,
    ),  # fmt: skip
}
#: The default planner of every command.
DEFAULT_PLANNER = PLANNER_PRESETS["default"]


def planner_from_dict(d: object, where: str = "planner") -> PlannerSpec:
    """A spec from its ``fgmc-planner/1`` object; keys left out take the values of the preset its
    ``name`` names (``paper``), else the ``default`` preset's (as ``decoder_from_dict``).

    Raises
    ------
    InputError
        Not an object, another format, an unknown key, or an impossible value (``where`` and the
        field named).
    """
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected a {PLANNER_FORMAT} object, got {type(d).__name__}")
    fmt = d.get("format", PLANNER_FORMAT)
    if fmt != PLANNER_FORMAT:
        raise InputError(f"{where}: format: expected {PLANNER_FORMAT!r}, got {fmt!r}")
    known = {f.name for f in dataclasses.fields(PlannerSpec)}
    unknown = sorted(set(d) - known - {"format"})
    if unknown:
        raise InputError(f"{where}: {unknown[0]}: unknown key (known: {', '.join(sorted(known))})")
    values = {k: v for k, v in d.items() if k != "format"}
    for key in ("k_ucb", "C", "alpha", "C_u", "alpha_u", "max_time_s"):
        if _whole(values.get(key)):
            values[key] = float(values[key])
    base = PLANNER_PRESETS.get(values.get("name"), DEFAULT_PLANNER) if isinstance(values.get("name"), str) else None
    try:
        return dataclasses.replace(base, **values) if base is not None else PlannerSpec(**values)
    except InputError as err:
        raise InputError(f"{where}: {err}") from None


def resolve_planner(name_or_path: str | os.PathLike[str] | PlannerSpec | None) -> PlannerSpec:
    """A spec from a preset name, a ``fgmc-planner/1`` file, or a spec; ``None``: the default."""
    if name_or_path is None:
        return DEFAULT_PLANNER
    if isinstance(name_or_path, PlannerSpec):
        return name_or_path
    return resolve_named(os.fspath(name_or_path), PLANNER_PRESETS, planner_from_dict, "planner")


def save_planner(spec: PlannerSpec, path: str | os.PathLike[str]) -> None:
    """Write the spec as a ``fgmc-planner/1`` file, atomically."""
    write_json_atomic(path, spec.to_dict())
