"""The paper's scenario (Table I, Sec. VI-A): noise, controls and the nominal start.

``CONVENTIONS.md`` fixes these values; every default of the library comes from here.
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array

#: Q_r, Q_t, Q_x of Table I (rad^2, m^2, m^2).
Q_R = np.diag([1e-3, 1e-3, 1e-2])
Q_T = np.diag([5e-2, 5e-2, 1e-3])
Q_X = np.diag([1e-4, 1e-3, 1e-3])
#: Nominal start distance (m) from the waypoints' centroid, along -x of the trajectory frame.
START_DISTANCE = 4.2
#: The paper's prior weight parameter sigma of eq. 22 (px); the initialisation's default is the
#: pixel noise its residuals have instead (``estimators.init.noise_sigma``).
INIT_SIGMA = 100.0
#: Degrees of freedom of the Student-t innovation density that updates the mixture weights
#: (``estimators.ekf.innovation_loglik``): a Gaussian whose scale is known only to within an
#: inverse-gamma factor. ``None`` would be the paper's Gaussian eq. 15 (``docs/estimators.md``
#: measures both).
INNOVATION_DOF = 4.0
#: Whether a message's receiver holds still through the whole message after the stationary
#: execution (the planner's ``hold``, ``running.receiver.Receiver``), instead of moving by its policy
#: (``docs/messages.md`` measures both).
MESSAGE_HOLD = False
#: Whether a message's search planner (mcts, greedy) may choose, step by step, to hold still
#: instead of moving (the planner's ``hold_action``, ``planners.with_hold``), unless the receiver
#: holds throughout (``hold``): a hold predicted with the hover's noise, so the search weighs holding
#: against the paper's moves. On by default in ``send``, ``run --message`` and ``experiment
#: --message-length`` since 2026-12-24 (``send`` since 2026-12-20). Against moving, paired: the
#: look-alike codebooks of the model world decode 4-5 times the symbols with no more wrong; the
#: physics world decodes more (+0.18 ± 0.08 per 4-symbol message) with a wrong share of 3.9 %
#: against 2.5 % that the runs do not separate (``docs/messages.md``, "The hold's search budget").
MESSAGE_HOLD_ACTION = True
#: The start's components per class (local minima of eq. 21, ``estimators.init.fit_pose_modes``)
#: and how often each is split along its most informative direction
#: (``estimators.mixture.split_informative``) of the ``default`` decoder
#: (``estimators.settings.StartSettings``): up to 4 minima per class, those eq. 22 (with the
#: noise's ``sigma``) leaves plausible, unsplit. ``docs/results.md`` measures it against the
#: paper's prior (``PAPER_START``, one Gaussian per class).
DEFAULT_INIT_MODES = 4
DEFAULT_INIT_SPLIT = 0
#: ``(init_modes, init_split)`` of the paper's prior: what a run folder without these keys started
#: from (message runs did until 2026-12-19), whatever the defaults above become.
PAPER_START = (1, 0)
#: Lateral steps (m) and yaw steps (deg) of the paper's control set.
LATERAL_STEPS = (-1.0, -0.5, 0.0, 0.5, 1.0)
YAW_STEPS_DEG = (-45.0, -25.0, -10.0, 0.0, 10.0, 25.0, 45.0)


def paper_Q() -> Array:
    """Process noise ``Q = diag(Q_r, Q_t, Q_x)``, shape (9, 9), additive on ``s``."""
    Q = np.zeros((9, 9))
    Q[0:3, 0:3] = Q_R
    Q[3:6, 3:6] = Q_T
    Q[6:9, 6:9] = Q_X
    return Q


def paper_R() -> Array:
    """Observation noise ``R = diag(10, 10)`` (px^2), shape (2, 2)."""
    return np.diag([10.0, 10.0])


def paper_actions(lateral: ArrayLike = LATERAL_STEPS, yaw_deg: ArrayLike = YAW_STEPS_DEG) -> Array:
    """The control set: every (lateral step, yaw) pair as ``u = (0, 0, yaw, 0, u_y, 0)``.

    Parameters
    ----------
    lateral : array-like of float
        Lateral steps ``u_y`` (m, body y = left).
    yaw_deg : array-like of float
        Yaw steps (deg, positive = counter-clockwise seen from above).

    Returns
    -------
    ndarray, shape (len(lateral) * len(yaw_deg), 6)
        35 actions for the defaults, ordered lateral-major.
    """
    rows = [(0.0, 0.0, np.radians(y), 0.0, float(uy), 0.0) for uy, y in itertools.product(lateral, yaw_deg)]
    return np.array(rows, dtype=float)


def nominal_start(waypoints: ArrayLike, distance: float = START_DISTANCE) -> Array:
    """Nominal receiver pose ``r = (omega, t)``: ``distance`` m along -x from the centroid.

    Parameters
    ----------
    waypoints : array-like, shape (M, n + 1, 3)
        Codebook waypoints (m); the centroid is over all of them.
    distance : float
        Metres along -x of the trajectory frame, at the centroid's height.

    Returns
    -------
    ndarray, shape (6,)
        ``omega = 0`` (looking along +x), ``t = centroid - (distance, 0, 0)``.
    """
    c = np.asarray(waypoints, dtype=float).reshape(-1, 3).mean(axis=0)
    return np.concatenate([np.zeros(3), c - np.array([distance, 0.0, 0.0])])


#: Spread of the true start around the nominal pose (documented in docs/model.md).
START_BEARING_MAX_DEG = 30.0
START_DISTANCE_SD = 0.2
START_HEIGHT_SD = 0.1
START_YAW_SD_DEG = 5.0
START_TILT_SD_DEG = 2.0


def perturbed_start(
    waypoints: ArrayLike, rng: np.random.Generator, bearing_max_deg: float = START_BEARING_MAX_DEG
) -> Array:
    """Draw a true start pose around the nominal one (the estimator never sees it).

    The receiver stands on a circle about the waypoints' centroid at bearing
    ``beta ~ U(-bearing_max, bearing_max)`` from the -x axis, distance
    ``4.2 + N(0, 0.2^2)`` m, height ``centroid + N(0, 0.1^2)`` m, yawed to face the centroid up to
    ``N(0, (5 deg)^2)``, with roll and pitch ``N(0, (2 deg)^2)``. Oblique bearings are what
    make the paper's codebook ambiguous (Fig. 4, 5).

    Parameters
    ----------
    waypoints : array-like, shape (M, n + 1, 3)
    rng : numpy.random.Generator
    bearing_max_deg : float
        Half-width of the bearing interval (deg); 0 gives the nominal bearing.

    Returns
    -------
    ndarray, shape (6,)
        ``(omega, t)``.
    """
    from fg_motioncomm.geometry import so3_exp, so3_log

    c = np.asarray(waypoints, dtype=float).reshape(-1, 3).mean(axis=0)
    beta = np.radians(rng.uniform(-bearing_max_deg, bearing_max_deg))
    dist = START_DISTANCE + rng.normal(0.0, START_DISTANCE_SD)
    t = c + np.array([-dist * np.cos(beta), -dist * np.sin(beta), rng.normal(0.0, START_HEIGHT_SD)])
    yaw = beta + np.radians(rng.normal(0.0, START_YAW_SD_DEG))
    roll, pitch = np.radians(rng.normal(0.0, START_TILT_SD_DEG, size=2))
    Rz = so3_exp([0.0, 0.0, yaw])
    Ry = so3_exp([0.0, pitch, 0.0])
    Rx = so3_exp([roll, 0.0, 0.0])
    return np.concatenate([so3_log(Rz @ Ry @ Rx), t])
