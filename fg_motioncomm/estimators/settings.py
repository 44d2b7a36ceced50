"""The decoder's settings groups, free of GTSAM so that a spec can be read and printed cheaply.

:class:`ISAM2Settings` (the per-hypothesis smoothers), :class:`StartSettings` (the Sec. IV start)
and :class:`MessageSettings` (what a symbol stream carries across a symbol boundary) are the
parts of :class:`~fg_motioncomm.estimators.decoder.DecoderSpec`. Each is frozen and refuses an
impossible value with one line that names the field and the value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from fg_motioncomm.errors import InputError
from fg_motioncomm.scenario import DEFAULT_INIT_MODES, DEFAULT_INIT_SPLIT

if TYPE_CHECKING:
    import gtsam


def _is_number(value: object) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool | np.bool_)


@dataclass(frozen=True)
class ISAM2Settings:
    """Settings of the per-hypothesis smoothers.

    The defaults are the decoder of record: a relinearising smoother on the ``Pose3`` chart over
    15 steps, chosen by its KL divergence from the particle reference posterior and by
    closed-loop decoding (``docs/estimators.md``, ``docs/results.md``). :meth:`ekf_twin` is the
    EKF's model and linearisation as a smoother (``ISAM2_PRESET_NAMES``).

    Parameters
    ----------
    lag : float
        Fixed lag in steps: states older than ``lag`` steps are marginalised (bounded cost).
    chart : {"pose3", "paper"}
        How the prior and the motion noise are modelled. ``"pose3"`` (default): a Gaussian on the
        ``Pose3`` tangent (``LinearContainerFactor`` prior, ``BetweenFactorPose3``), the
        covariances mapped to first order (``factors.motion_noise_covariance``). ``"paper"``: the
        paper's additive Gaussian noise on ``(omega, t)`` (``factors.paper_*``), the EKF's own
        model: ``CustomFactor``s when relinearising, otherwise the same factors linearised once
        (``LinearContainerFactor``s, no Python callbacks).
    relinearize : bool
        ``True`` (default) lets iSAM2 relinearise; ``False`` keeps every factor at its first
        estimate, the point it was created at, which is where the EKF linearises it too
        (first-estimate Jacobians). With ``chart="paper"``, ``relinearize=False`` and ``lag=5``
        (:meth:`ekf_twin`) the smoother is the EKF's model and linearisation as a smoother;
        ``docs/estimators.md`` compares the combinations against a particle-filter reference.
    relinearize_threshold : float
        iSAM2 relinearisation threshold on the tangent-space delta (with ``relinearize``).
    relinearize_skip : int
        Check for relinearisation every ``relinearize_skip`` updates (with ``relinearize``).
    projection : {"builtin", "custom"}
        ``GenericProjectionFactorCal3_S2`` (default, faster) or our ``CustomFactor``.
    reuse_factor_slots : bool
        iSAM2's ``findUnusedFactorSlots``: put new factors into the slots that marginalisation
        emptied. Without it the factor list grows by one empty slot per marginalised factor
        (measured: 3800 slots after 1000 steps instead of 19, and a step 13 % slower, with
        means and log-weights equal to 1e-9; ``tests/test_isam2.py`` checks bounded slots and equal
        estimates, to 1e-8, over 150 steps).
    """

    lag: float = 15.0
    chart: str = "pose3"
    relinearize: bool = True
    relinearize_threshold: float = 0.01
    relinearize_skip: int = 1
    projection: str = "builtin"
    reuse_factor_slots: bool = True

    def __post_init__(self) -> None:
        """Refuse impossible settings (one line naming the field, as ``DPWParams`` does)."""
        if not (_is_number(self.lag) and math.isfinite(self.lag) and self.lag >= 1):
            raise InputError(f"lag: must be a number of steps >= 1, got {self.lag!r}")
        if self.chart not in ("paper", "pose3"):
            raise InputError(f"chart: expected 'paper' or 'pose3', got {self.chart!r}")
        if not isinstance(self.relinearize, bool | np.bool_):
            raise InputError(f"relinearize: expected True or False, got {self.relinearize!r}")
        if self.projection not in ("builtin", "custom"):
            raise InputError(f"projection: expected 'builtin' or 'custom', got {self.projection!r}")
        t = self.relinearize_threshold
        if not (_is_number(t) and math.isfinite(t) and t > 0):
            raise InputError(f"relinearize_threshold: must be a positive number, got {t!r}")
        skip = self.relinearize_skip
        if not (isinstance(skip, int | np.integer) and not isinstance(skip, bool) and skip >= 1):
            raise InputError(f"relinearize_skip: must be an integer >= 1, got {skip!r}")
        if not isinstance(self.reuse_factor_slots, bool | np.bool_):
            raise InputError(f"reuse_factor_slots: expected True or False, got {self.reuse_factor_slots!r}")

    @classmethod
    def ekf_twin(cls, **changes: object) -> ISAM2Settings:
        """The EKF's twin: the paper's chart, first-estimate Jacobians, a lag of 5 steps.

        In the linear limit and at 0.01 x the paper's noise it gives the EKF's class weights
        (``tests/test_isam2.py``); it was the default before the relinearising smoother.
        ``changes`` override single fields.
        """
        return cls(**{"lag": 5.0, "chart": "paper", "relinearize": False, **changes})  # type: ignore[arg-type]

    @classmethod
    def preset(cls, name: str) -> ISAM2Settings:
        """The settings of a named preset (``ISAM2_PRESET_NAMES``); an unknown name is an ``InputError``."""
        if name not in ISAM2_PRESET_NAMES:
            raise InputError(f"preset: expected one of {', '.join(ISAM2_PRESET_NAMES)}, got {name!r}")
        return cls() if name == "relinearising" else cls.ekf_twin()

    def isam2_params(self) -> gtsam.ISAM2Params:
        """The ``gtsam.ISAM2Params`` for these settings."""
        import gtsam

        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self.relinearize_threshold)
        p.relinearizeSkip = self.relinearize_skip
        p.enableRelinearization = self.relinearize
        p.findUnusedFactorSlots = self.reuse_factor_slots
        return p


#: Named settings: ``"relinearising"`` is ``ISAM2Settings()`` (the default decoder),
#: ``"ekf-twin"`` is :meth:`ISAM2Settings.ekf_twin`.
ISAM2_PRESET_NAMES = ("relinearising", "ekf-twin")


#: ``StartSettings.sigma_px`` of the start whose eq. 22 sigma is the noise the residuals have.
NOISE_SIGMA = "noise"


@dataclass(frozen=True)
class StartSettings:
    """How the belief starts from the stationary execution (Sec. IV).

    Parameters
    ----------
    sigma_px : float or "noise"
        Eq. 22's ``sigma`` (px). ``"noise"`` (default): the pixel noise the fit residuals have
        under the declared ``R``, ``Q`` and hold noise (:func:`~fg_motioncomm.estimators.init.noise_sigma`);
        the paper's is 100 (:data:`~fg_motioncomm.scenario.INIT_SIGMA`).
    modes : int
        Local minima of eq. 21 kept per class, >= 1 (1: one Gaussian per class, the paper's).
    split : int
        How often every start component is split along its most informative direction, 0..3
        (each split triples it; :func:`~fg_motioncomm.estimators.mixture.split_informative`).
    tilt_deg : float or None
        Condition the start on a level receiver, roll and pitch known to this standard deviation
        (deg, > 0; :func:`~fg_motioncomm.estimators.tilt.condition_on_tilt`); ``None``: not at all.
    """

    sigma_px: float | str = NOISE_SIGMA
    modes: int = DEFAULT_INIT_MODES
    split: int = DEFAULT_INIT_SPLIT
    tilt_deg: float | None = None

    def __post_init__(self) -> None:
        """Refuse impossible settings (one line naming the field)."""
        s = self.sigma_px
        if s != NOISE_SIGMA and not (_is_number(s) and math.isfinite(s) and s > 0):
            raise InputError(f"start.sigma_px: expected a positive number of pixels or 'noise', got {s!r}")
        if not (isinstance(self.modes, int | np.integer) and not isinstance(self.modes, bool) and self.modes >= 1):
            raise InputError(f"start.modes: expected a whole number >= 1, got {self.modes!r}")
        split = self.split
        if not (isinstance(split, int | np.integer) and not isinstance(split, bool) and 0 <= split <= 3):
            raise InputError(f"start.split: expected a whole number from 0 to 3 (27 pieces each), got {split!r}")
        t = self.tilt_deg
        if t is not None and not (_is_number(t) and math.isfinite(t) and t > 0):
            raise InputError(f"start.tilt_deg: expected a positive number of degrees or null, got {t!r}")

    @property
    def sigma(self) -> float | None:
        """Eq. 22's sigma (px) as ``initialise_belief`` takes it: ``None`` for ``"noise"``."""
        return None if self.sigma_px == NOISE_SIGMA else float(self.sigma_px)

    @property
    def tilt_std(self) -> float | None:
        """The tilt's standard deviation in radians, ``None`` without one."""
        return None if self.tilt_deg is None else math.radians(float(self.tilt_deg))


@dataclass(frozen=True)
class MessageSettings:
    """What a message's receiver carries from one symbol to the next (``running.message``).

    Parameters
    ----------
    max_modes : int
        Most pose modes carried across a symbol boundary, >= 1
        (:func:`~fg_motioncomm.running.boundary.next_symbol_prior`).
    lookback : bool
        An erased symbol stays open to the evidence of the symbols after it and may be decided
        late (:func:`~fg_motioncomm.running.boundary.lookback_prior`); ``False``: an erasure is
        final at the symbol's end.
    """

    max_modes: int = 2
    lookback: bool = True

    def __post_init__(self) -> None:
        """Refuse impossible settings (one line naming the field)."""
        m = self.max_modes
        if not (isinstance(m, int | np.integer) and not isinstance(m, bool) and m >= 1):
            raise InputError(f"message.max_modes: expected a whole number >= 1, got {m!r}")
        if not isinstance(self.lookback, bool | np.bool_):
            raise InputError(f"message.lookback: expected true or false, got {self.lookback!r}")


@dataclass(frozen=True)
class ParticleSettings:
    """The class weights from one online SMC sampler per class (``estimators.particle``).

    The smoothers (or the EKF) keep the pose hypotheses; the class posterior they carry is
    replaced at every step by the samplers' ``P(m | z_1:k)`` (eq. 22's start weights times each
    class's evidence estimate), the same target as the particle reference.

    Parameters
    ----------
    count : int
        Particles per class, 0 (the weights are the hypotheses' own marginal likelihoods,
        eq. 15) or >= 100.
    window : int
        Newest states each Metropolis-Hastings move updates jointly, >= 1.
    moves : int
        Moves after each resampling, >= 0.
    iterations : int
        Linearisation points of the proposal, >= 1 (the iterated EKF's).
    clutter_share : float
        Share of a detection's likelihood that is a false alarm uniform over the image, in
        [0, 0.5]: ``(1 - e) N(z; h(s), R) + e / (W H)``. 0 is eq. 10 exactly.
    seed : int
        The seed of the samplers' random stream, >= 0 (a replay of a log draws the same
        particles; every episode draws the same normals).
    """

    count: int = 0
    window: int = 2
    moves: int = 1
    iterations: int = 3
    clutter_share: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        """Refuse impossible settings (one line naming the field)."""

        def whole(key: str, low: int) -> None:
            v = getattr(self, key)
            if not (isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= low):
                raise InputError(f"particles.{key}: expected a whole number >= {low}, got {v!r}")
            object.__setattr__(self, key, int(v))

        c = self.count
        if not (isinstance(c, int | np.integer) and not isinstance(c, bool) and (c == 0 or c >= 100)):
            raise InputError(f"particles.count: expected 0 (off) or a whole number >= 100, got {c!r}")
        object.__setattr__(self, "count", int(c))
        whole("window", 1)
        whole("moves", 0)
        whole("iterations", 1)
        whole("seed", 0)
        e = self.clutter_share
        if not (_is_number(e) and 0.0 <= float(e) <= 0.5):
            raise InputError(f"particles.clutter_share: expected a number in [0, 0.5], got {e!r}")
        object.__setattr__(self, "clutter_share", float(e))

    @property
    def enabled(self) -> bool:
        """Whether the samplers weigh the classes."""
        return self.count > 0
