"""The decoder spec: every setting of how a receiver decodes, as one named, recorded value.

A :class:`DecoderSpec` is what ``fgmc-decoder/1`` (``CONVENTIONS.md``) writes: the estimator,
the weights' innovation density, the outlier gate, the Sec. IV start, the smoothers' settings,
the mixture management, what a message carries across symbols and the decision threshold.
Every log, trace, experiment row and summary arm records the spec it was decoded with, and a
replay decodes with the log's spec unless told another, so that a run is reproduced exactly.

Presets (:data:`PRESETS`, :func:`preset`):

- ``default``: the project's recommended decoder (iSAM2 per hypothesis, Student-t weights with
  :data:`~fg_motioncomm.scenario.INNOVATION_DOF` degrees of freedom, the outlier gate, a start
  of up to 4 local minima per class weighed with the noise's sigma).
- ``paper``: the seed paper's receiver, Algorithm 1 with eq. 15's Gaussian weights, no outlier
  gate, the Sec. IV start with ``sigma = 100`` px and one Gaussian per class.
- ``ekf-twin``: the default with the smoother set to the EKF's chart and first-estimate
  Jacobians (:meth:`~fg_motioncomm.estimators.settings.ISAM2Settings.ekf_twin`), for the
  equivalence tests of ``docs/estimators.md``.

A spec is a value: print it (:meth:`DecoderSpec.to_dict`), compare it, save it
(:func:`save_decoder`) and load it (:func:`load_decoder`, :func:`resolve_decoder`). A key left
out of a file takes the ``default`` preset's value; an unknown key or an impossible value is
refused with one line that names the field and the value.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass, field
from typing import Any

from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators import ESTIMATORS
from fg_motioncomm.estimators.mixture import MixtureSettings
from fg_motioncomm.estimators.settings import (
    NOISE_SIGMA,
    ISAM2Settings,
    MessageSettings,
    ParticleSettings,
    StartSettings,
)
from fg_motioncomm.formats.episode import DECODER_FORMAT, EpisodeLog
from fg_motioncomm.formats.jsonio import json_differences, read_spec_file, resolve_named, write_json_atomic
from fg_motioncomm.scenario import INIT_SIGMA, INNOVATION_DOF

#: The decision threshold of the default decoder and of the paper (Sec. VI-A).
DEFAULT_THRESHOLD = 0.95
#: The default decoder's class weights: online SMC samplers (``docs/estimators.md``, "The
#: decoder of record"); a false-alarm share keeps one bad detection from removing a class.
DEFAULT_PARTICLE_SETTINGS = ParticleSettings(count=4000, clutter_share=0.01)


@dataclass(frozen=True)
class DecoderSpec:
    """How a receiver decodes (``fgmc-decoder/1``).

    Parameters
    ----------
    name : str
        A label: the preset it was made from, or a name of the user's. Two specs with equal
        fields but other names decode alike.
    estimator : {"isam2", "ekf"}
        The iSAM2 graphs per hypothesis or the batched EKF (Algorithm 1).
    innovation_dof : float or None
        ``None``: the paper's Gaussian weight update (eq. 15); a number > 0: a Student-t
        innovation density with that many degrees of freedom (``estimators.ekf.innovation_loglik``).
    outlier_gate : bool
        A detection that a hypothesis explains less well than clutter is clutter to it.
    start : StartSettings
        The Sec. IV start: eq. 22's sigma, minima kept per class, splits, tilt prior.
    isam2 : ISAM2Settings
        The smoothers' lag, chart and relinearisation (applies where ``estimator`` is ``isam2``).
    mixture : MixtureSettings or None
        Prune, merge, cap and split the components after every step
        (:func:`~fg_motioncomm.estimators.mixture.manage_mixture`); ``None``: the components stay
        those of the start.
    message : MessageSettings
        What a message's receiver carries from one symbol to the next.
    particles : ParticleSettings
        Class weights from one online SMC sampler per class (``count`` > 0), or from the
        hypotheses' own marginal likelihoods (``count`` 0).
    threshold : float
        The decision threshold, in (0, 1): a class is decided while its probability exceeds it.
    """

    name: str = "default"
    estimator: str = "isam2"
    innovation_dof: float | None = INNOVATION_DOF
    outlier_gate: bool = True
    start: StartSettings = field(default_factory=StartSettings)
    isam2: ISAM2Settings = field(default_factory=ISAM2Settings)
    mixture: MixtureSettings | None = None
    message: MessageSettings = field(default_factory=MessageSettings)
    particles: ParticleSettings = field(default_factory=lambda: DEFAULT_PARTICLE_SETTINGS)
    threshold: float = DEFAULT_THRESHOLD

    def __post_init__(self) -> None:
        """Refuse impossible settings (one line naming the field and the value)."""
        if not isinstance(self.name, str) or not self.name.strip():
            raise InputError(f"name: expected a non-empty string, got {self.name!r}")
        if self.estimator not in ESTIMATORS:
            raise InputError(f"estimator: unknown estimator {self.estimator!r} (choose from {', '.join(ESTIMATORS)})")
        dof = self.innovation_dof
        if dof is not None:
            if isinstance(dof, bool) or not isinstance(dof, int | float) or not (math.isfinite(dof) and dof > 0):
                raise InputError(f"innovation_dof: expected a positive number or null, got {dof!r}")
            object.__setattr__(self, "innovation_dof", float(dof))
        if not isinstance(self.outlier_gate, bool):
            raise InputError(f"outlier_gate: expected true or false, got {self.outlier_gate!r}")
        for key, kind in (("start", StartSettings), ("isam2", ISAM2Settings), ("message", MessageSettings),
                          ("particles", ParticleSettings)):  # fmt: skip
            if not isinstance(getattr(self, key), kind):
                raise InputError(f"{key}: expected {kind.__name__}, got {getattr(self, key)!r}")
        if self.mixture is not None and not isinstance(self.mixture, MixtureSettings):
            raise InputError(f"mixture: expected MixtureSettings or None, got {self.mixture!r}")
        t = self.threshold
        if isinstance(t, bool) or not isinstance(t, int | float) or not 0.0 < t < 1.0:
            raise InputError(f"threshold: expected a probability between 0 and 1 (exclusive), got {t!r}")
        object.__setattr__(self, "threshold", float(t))

    def replace(self, **changes: Any) -> DecoderSpec:
        """A copy with ``changes`` (checked as a new spec)."""
        return dataclasses.replace(self, **changes)

    def with_estimator(self, estimator: str | None) -> DecoderSpec:
        """This spec decoding with ``estimator`` (``None``: unchanged); the name is kept."""
        return self if estimator is None or estimator == self.estimator else self.replace(estimator=estimator)

    def to_dict(self) -> dict[str, Any]:
        """The ``fgmc-decoder/1`` object: every key, in the order of ``CONVENTIONS.md``."""
        s = self.start
        return {
            "format": DECODER_FORMAT,
            "name": self.name,
            "estimator": self.estimator,
            "innovation_dof": self.innovation_dof,
            "outlier_gate": self.outlier_gate,
            "start": {"sigma_px": s.sigma_px, "modes": int(s.modes), "split": int(s.split), "tilt_deg": s.tilt_deg},
            "isam2": dataclasses.asdict(self.isam2),
            "mixture": None if self.mixture is None else dataclasses.asdict(self.mixture),
            "message": dataclasses.asdict(self.message),
            "particles": dataclasses.asdict(self.particles),
            "threshold": self.threshold,
        }

    def settings(self) -> dict[str, Any]:
        """:meth:`to_dict` without ``format`` and ``name``: what decides how it decodes."""
        d = self.to_dict()
        del d["format"], d["name"]
        return d

    def differences(self, other: DecoderSpec) -> list[str]:
        """The settings (dotted keys) where ``other`` decodes differently, ``"key: mine -> other's"`` (JSON values)."""
        return json_differences(self.settings(), other.settings())

    def describe(self) -> str:
        """One line for a command's header: the name, the estimator, and what differs from its preset."""
        base = PRESETS.get(self.name)
        diff = [] if base is None else base.with_estimator(self.estimator).differences(self)
        tail = f" ({'; '.join(diff)})" if diff else ""
        return f"decoder {self.name} ({self.estimator}){tail}"


#: The named presets (``CONVENTIONS.md``): ``default``, ``paper`` and ``ekf-twin``.
PRESETS: dict[str, DecoderSpec] = {
    "default": DecoderSpec(),
    "paper": DecoderSpec(
        name="paper",
        estimator="ekf",
        innovation_dof=None,
        outlier_gate=False,
        start=StartSettings(sigma_px=INIT_SIGMA, modes=1, split=0),
        particles=ParticleSettings(),
    ),
    "ekf-twin": DecoderSpec(name="ekf-twin", isam2=ISAM2Settings.ekf_twin(), particles=ParticleSettings()),
}
#: The default decoder of every command and of the Python API.
DEFAULT_DECODER = PRESETS["default"]


def _section(d: object, key: str, kind: type, base: object) -> object:
    """A settings group from its JSON object, keys left out taken from ``base``."""
    if d is None and kind is MixtureSettings:
        return None
    if not isinstance(d, dict):
        raise InputError(f"{key}: expected an object, got {d!r}")
    names = {f.name for f in dataclasses.fields(kind)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise InputError(f"{key}.{unknown[0]}: unknown key (known: {', '.join(sorted(names))})")
    values = dataclasses.asdict(base) if base is not None else {}  # type: ignore[call-overload]
    values.update(d)
    if kind is ISAM2Settings and isinstance(values.get("lag"), int) and not isinstance(values["lag"], bool):
        values["lag"] = float(values["lag"])
    try:
        return kind(**values)
    except InputError as err:
        msg = str(err)
        raise InputError(msg if msg.startswith(f"{key}.") else f"{key}.{msg}") from None
    except TypeError as err:
        raise InputError(f"{key}: {err}") from None


def decoder_from_dict(d: object, where: str = "decoder") -> DecoderSpec:
    """A spec from its ``fgmc-decoder/1`` object; keys left out take the values of the preset it names.

    A ``name`` that is a preset (``paper``, ``ekf-twin``) fills the keys left out from that
    preset, any other name (or none) from ``default``: so CONVENTIONS' ``paper`` object, written
    before the ``particles`` key existed, is still exactly the paper's receiver.

    Parameters
    ----------
    d : dict
        The object (``format`` may be left out; if given it must be ``fgmc-decoder/1``).
    where : str
        What to name in a refusal (a file, or ``decoder`` of a log).

    Raises
    ------
    InputError
        Not an object, another format, an unknown key, or an impossible value (the message names
        ``where`` and the field).
    """
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected a {DECODER_FORMAT} object, got {type(d).__name__}")
    fmt = d.get("format", DECODER_FORMAT)
    if fmt != DECODER_FORMAT:
        raise InputError(f"{where}: format: expected {DECODER_FORMAT!r}, got {fmt!r}")
    known = {f.name for f in dataclasses.fields(DecoderSpec)} | {"format"}
    unknown = sorted(set(d) - known)
    if unknown:
        raise InputError(f"{where}: {unknown[0]}: unknown key (known: {', '.join(sorted(known))})")
    # Keys left out take the named preset's values (``default`` for any other name): the
    # CONVENTIONS object of ``paper`` predates the particle weights and must stay the paper's receiver.
    named = d.get("name")
    base = PRESETS.get(named, DEFAULT_DECODER) if isinstance(named, str) else DEFAULT_DECODER
    try:
        values: dict[str, Any] = {
            "name": d.get("name", base.name),
            "estimator": d.get("estimator", base.estimator),
            "innovation_dof": d.get("innovation_dof", base.innovation_dof),
            "outlier_gate": d.get("outlier_gate", base.outlier_gate),
            "threshold": d.get("threshold", base.threshold),
        }
        for key, kind in (("start", StartSettings), ("isam2", ISAM2Settings), ("message", MessageSettings),
                          ("particles", ParticleSettings)):  # fmt: skip
            values[key] = _section(d[key], key, kind, getattr(base, key)) if key in d else getattr(base, key)
        if "mixture" in d:
            values["mixture"] = _section(d["mixture"], "mixture", MixtureSettings, MixtureSettings())
        return DecoderSpec(**values)
    except InputError as err:
        raise InputError(f"{where}: {err}") from None


def load_decoder(path: str | os.PathLike[str]) -> DecoderSpec:
    """Read a ``fgmc-decoder/1`` file; a refusal names the file and the field."""
    return read_spec_file(path, decoder_from_dict, "decoder", PRESETS)


def resolve_decoder(name_or_path: str | os.PathLike[str] | DecoderSpec | None) -> DecoderSpec:
    """A spec from a preset name, a file path, or a spec (returned as is); ``None``: the default.

    Raises
    ------
    InputError
        An unknown preset (the message lists them), a missing file, or a file that is not a spec.
    """
    if name_or_path is None:
        return DEFAULT_DECODER
    if isinstance(name_or_path, DecoderSpec):
        return name_or_path
    return resolve_named(os.fspath(name_or_path), PRESETS, decoder_from_dict, "decoder")


def log_decoder(log: EpisodeLog) -> DecoderSpec | None:
    """The decoder spec a log records (its ``decoder`` object), ``None`` when it records none.

    Raises
    ------
    InputError
        A recorded object that is not a valid spec (``decoder: start.modes: ...``).
    """
    return None if log.decoder is None else decoder_from_dict(log.decoder, "decoder")


def decoder_for(
    log: EpisodeLog, decoder: DecoderSpec | str | None = None, estimator: str | None = None
) -> DecoderSpec:
    """The spec a log decodes with: ``decoder`` when given, else the one it records, else ``default``.

    ``estimator`` (``None``: the spec's) overrides the spec's estimator.
    """
    spec = resolve_decoder(decoder) if decoder is not None else (log_decoder(log) or DEFAULT_DECODER)
    return spec.with_estimator(estimator)


def decoder_json(spec: DecoderSpec) -> str:
    """The spec as indented JSON text (``fgmc decoder show``), ending with a newline."""
    return json.dumps(spec.to_dict(), indent=2) + "\n"


def save_decoder(spec: DecoderSpec, path: str | os.PathLike[str]) -> None:
    """Write the spec as a ``fgmc-decoder/1`` file, atomically (no half-written file)."""
    write_json_atomic(path, spec.to_dict())


__all__ = [
    "DECODER_FORMAT",
    "DEFAULT_DECODER",
    "NOISE_SIGMA",
    "PRESETS",
    "DecoderSpec",
    "decoder_from_dict",
    "decoder_json",
    "decoder_for",
    "load_decoder",
    "log_decoder",
    "resolve_decoder",
    "save_decoder",
]
