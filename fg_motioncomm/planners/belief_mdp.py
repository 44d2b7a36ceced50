"""The belief-state MDP of Sec. V-A as a generative model: Algorithm 2 around the batched EKF.

A state is a Gaussian-mixture belief (eq. 23), an action a row of the control table (the paper's
35 lateral-step x yaw controls by default, optionally with a *hold*: the receiver hovers, which is
predicted with the hover's noise instead of ``Q``'s receiver block, so that the search can weigh
holding still against moving; ``docs/planners.md``). :meth:`BeliefMDP.generate` samples ``(b', r)``:

1. predict every hypothesis with Algorithm 1 (lines 2-6);
2. sample ``z`` from the predicted mixture ``sum_m phi_m N(h(mu_bar_m), H_m)`` (eqs. 24-25);
3. if the sampled hypothesis puts its sender behind its camera, or ``z`` falls outside the image,
   the observation is *missing*, exactly as the real camera would report it: ``b'`` is the
   prediction with unchanged weights and the reward is 0; otherwise ``b'`` is Algorithm 1's
   update with ``z``;
4. ``r = log max(H(b), floor) - log max(H(b'), floor)`` (eq. 27, :mod:`.reward`).

The updater is the estimator's own (:class:`~fg_motioncomm.estimators.ekf.MultiHypothesisEKF`):
its camera, noise, clutter model and waypoint schedule. Two implementations, as for the EKF:
:func:`sample_transition` is Algorithm 2 written with the numpy EKF, line by line
(``backend="numpy"``); the default ``backend="numba"`` runs the compiled
:func:`._kernels.belief_step` on the estimator's compiled kernels, which is what the searches
call. ``tests/test_planners.py`` holds the two to 1e-10. The planners never look inside a belief;
they hand slots of a belief *store* (:class:`._kernels.BeliefStore`, arrays indexed by tree node)
to the compiled kernel.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import ENTROPY_FLOOR, GaussianMixtureBelief
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF, empty_prediction, kernel_dof, step_noise
from fg_motioncomm.geometry import Array
from fg_motioncomm.planners import _kernels
from fg_motioncomm.planners.base import action_table
from fg_motioncomm.planners.reward import log_entropy_reward
from fg_motioncomm.scenario import paper_actions

#: Implementations of Algorithm 2 accepted by :class:`BeliefMDP`.
BACKENDS = ("numba", "numpy")


@dataclass(frozen=True)
class Transition:
    """One sample of Algorithm 2.

    Attributes
    ----------
    belief : GaussianMixtureBelief
        ``b'`` after ``b.k + 1`` steps.
    reward : float
        Eq. 27.
    observed : bool
        Whether the sampled observation was inside the image (else ``b'`` is a prediction).
    z : ndarray, shape (2,), or None
        The sampled observation (px) when observed.
    """

    belief: GaussianMixtureBelief
    reward: float
    observed: bool
    z: Array | None


@dataclass(frozen=True, eq=False)
class BeliefMDP:
    """Generative belief MDP: Algorithm 2 with the estimator's EKF as the updater.

    Parameters
    ----------
    ekf : MultiHypothesisEKF
        Gives the waypoints (hypothesis order), camera, ``Q``, ``R`` and clutter model.
    actions : ndarray, shape (A, 6)
        Control table ``u = (u_rot, u_trans)`` (rad, m); default
        :func:`~fg_motioncomm.scenario.paper_actions` (35 actions).
    entropy_floor : float
        Floor (nats) on both entropies of eq. 27.
    backend : {"numba", "numpy"}
        How :meth:`transition` and :meth:`generate` compute Algorithm 2: ``"numba"`` (default)
        with the compiled :func:`._kernels.belief_step`, the searches' kernel; ``"numpy"`` with
        :func:`sample_transition`, the readable reference. The searches (MCTS, greedy) only run
        the compiled kernel and refuse a ``"numpy"`` MDP.
    classes : tuple of int, optional
        Class of each mixture component (set by :meth:`for_belief`; ``None``: one per class).
    hold_action : int, optional
        Row of ``actions`` that is a *hold* (a zero row, :func:`~.base.with_hold`): the receiver
        hovers instead of moving, and that action is predicted with ``hold_noise`` as its
        receiver block instead of ``Q``'s (the sender's block stays ``Q``'s). ``None`` (default):
        every row is a move, predicted with ``Q`` as in the paper.
    hold_noise : array-like, shape (6, 6), optional
        The receiver's process noise over one held step (rad^2, m^2), symmetric positive
        definite; required with ``hold_action``.
    """

    ekf: MultiHypothesisEKF
    actions: Array = field(default_factory=paper_actions)
    entropy_floor: float = ENTROPY_FLOOR
    backend: str = "numba"
    classes: tuple[int, ...] | None = None
    hold_action: int | None = None
    hold_noise: Array | None = None
    _model: _kernels.BeliefModel = field(init=False, repr=False)
    _ekf_numpy: MultiHypothesisEKF | None = field(init=False, repr=False)
    _variants: dict = field(init=False, repr=False)

    def __post_init__(self) -> None:
        acts = action_table(self.actions)
        object.__setattr__(self, "actions", acts)
        if not float(self.entropy_floor) > 0.0:
            raise ValueError(f"entropy_floor: must be positive, got {self.entropy_floor!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend: expected 'numba' or 'numpy', got {self.backend!r}")
        ekf = self.ekf
        Q_actions = np.repeat(np.asarray(ekf.Q, dtype=float)[None], acts.shape[0], axis=0)
        if self.hold_action is not None:
            h = self.hold_action
            if isinstance(h, bool) or int(h) != h or not 0 <= int(h) < acts.shape[0] or np.any(acts[int(h)] != 0.0):
                raise ValueError(f"hold_action: expected a zero row in 0..{acts.shape[0] - 1}, got {h!r}")
            if self.hold_noise is None:
                raise ValueError("hold_noise: required with hold_action (the receiver's noise over a held step)")
            hold = np.array(self.hold_noise, dtype=float)
            Q_actions[int(h)] = step_noise(ekf.Q, hold, "hold_noise")  # checks it: symmetric positive definite
            hold.setflags(write=False)
            object.__setattr__(self, "hold_action", int(h))
            object.__setattr__(self, "hold_noise", hold)
        elif self.hold_noise is not None:
            raise ValueError("hold_noise: given without hold_action (which row of the table holds)")
        n = ekf.waypoints.shape[1] - 1
        disp = np.stack([ekf.displacement(j) for j in range(n + 1)])  # row j(k), (n + 1, M_classes, 3)
        M = ekf.n_hypotheses
        classes = np.arange(M, dtype=np.int64) if self.classes is None else np.array(self.classes, dtype=np.int64)
        if classes.ndim != 1 or classes.size < 1 or classes.min() < 0 or classes.max() >= M:
            raise ValueError(f"classes: expected component classes in 0..{M - 1}, got {self.classes!r}")
        grouped = not (classes.size == M and bool(np.all(classes == np.arange(M))))
        if grouped:
            disp = disp[:, classes]  # each component moves with its class's waypoints
        disp = np.ascontiguousarray(disp)
        cam = ekf.camera
        model = _kernels.BeliefModel(
            actions=acts,
            disp=disp,
            Q=np.ascontiguousarray(Q_actions),
            K=np.ascontiguousarray(cam.K),
            R_cb=np.ascontiguousarray(cam.R_cb),
            t_cb=np.ascontiguousarray(cam.t_cb),
            R=np.ascontiguousarray(ekf.R),
            min_depth=float(cam.min_depth),
            clutter_loglik=float(ekf.clutter_loglik),
            outlier_gate=bool(ekf.outlier_gate),
            innovation_dof=kernel_dof(ekf.innovation_dof),
            width=float(cam.width),
            height=float(cam.height),
            entropy_floor=float(self.entropy_floor),
            n=int(n),
            classes=classes,
            n_classes=int(M),
            grouped=bool(grouped),
        )
        object.__setattr__(self, "_model", model)
        object.__setattr__(self, "_variants", {})
        # the compiled step updates every hypothesis in front of its camera, however far off the
        # image it predicts the sender (no Camera.can_explain margin): so does its numpy twin
        numpy_ekf = None
        if self.backend == "numpy":
            numpy_ekf = dataclasses.replace(ekf, backend="numpy", explain_margin=math.inf)
        object.__setattr__(self, "_ekf_numpy", numpy_ekf)

    @property
    def n_actions(self) -> int:
        """Number of actions ``A``."""
        return int(self.actions.shape[0])

    @property
    def moves(self) -> Array:
        """The action table without its hold row (all of it when there is none), shape (A', 6)."""
        if self.hold_action is None:
            return self.actions
        return np.delete(self.actions, self.hold_action, axis=0)

    @property
    def n_hypotheses(self) -> int:
        """Number of hypotheses (mixture components) of the beliefs this MDP takes."""
        return int(self._model.classes.shape[0])

    def for_belief(self, belief: GaussianMixtureBelief) -> BeliefMDP:
        """This MDP for ``belief``'s components: itself, or (cached) one whose components carry its classes.

        The planners call it before each search, so that a belief of several components per
        class (or a layout that changed) is simulated with each component moving with its
        class's waypoints and the reward on the *class* entropy.
        """
        key = None if belief.one_per_class else tuple(int(c) for c in belief.classes)
        if key == self.classes or (key is None and self.classes is None):
            return self
        if belief.n_classes != self.ekf.n_hypotheses:
            raise ValueError(f"belief: has {belief.n_classes} classes, the MDP's codebook {self.ekf.n_hypotheses}")
        if key not in self._variants:
            self._variants[key] = dataclasses.replace(self, classes=key)
        return self._variants[key]

    def model_tuple(self) -> _kernels.BeliefModel:
        """The constants handed to the kernels (see :func:`._kernels.belief_step`)."""
        return self._model

    def new_store(self, capacity: int) -> _kernels.BeliefStore:
        """Empty belief store with ``capacity`` slots plus scratch (see :func:`._kernels.belief_step`)."""
        M = self.n_hypotheses
        p = empty_prediction(M)  # scratch of the compiled prediction
        return _kernels.BeliefStore(
            mean=np.zeros((capacity, M, 9)),
            cov=np.zeros((capacity, M, 9, 9)),
            log_weights=np.zeros((capacity, M)),
            k=np.zeros(capacity, dtype=np.int64),
            entropy=np.zeros(capacity),
            observed=np.zeros(capacity, dtype=np.bool_),
            pred_mean=p.mean,
            pred_cov=p.cov,
            z_hat=p.z_hat,
            depth=p.depth,
            G=p.G,
            S=p.S,
            z=np.empty(2),
        )

    def load(self, store: _kernels.BeliefStore, slot: int, belief: GaussianMixtureBelief) -> None:
        """Copy ``belief`` into slot ``slot`` of ``store`` (with its entropy)."""
        if belief.n_hypotheses != self.n_hypotheses:
            raise ValueError(f"belief: expected {self.n_hypotheses} hypotheses, got {belief.n_hypotheses}")
        store.mean[slot] = belief.mean
        store.cov[slot] = belief.cov
        store.log_weights[slot] = belief.log_weights
        store.k[slot] = belief.k
        store.entropy[slot] = belief.entropy
        store.observed[slot] = True

    def belief_at(self, store: _kernels.BeliefStore, slot: int) -> GaussianMixtureBelief:
        """A copy of the belief in slot ``slot`` of ``store``."""
        classes = self._model.classes if self._model.grouped else None
        return GaussianMixtureBelief.trusted(
            store.mean[slot].copy(), store.cov[slot].copy(), store.log_weights[slot].copy(), int(store.k[slot]),
            classes, self._model.n_classes,
        )  # fmt: skip

    def transition(self, belief: GaussianMixtureBelief, action: int, u_hyp: float, normals: ArrayLike) -> Transition:
        """Algorithm 2 with given random numbers (deterministic; what the searches run).

        Parameters
        ----------
        belief : GaussianMixtureBelief
        action : int
            Row of :attr:`actions`.
        u_hyp : float
            Uniform in [0, 1): the hypothesis ``m`` of eq. 25 is the first whose cumulative
            weight exceeds it.
        normals : array-like, shape (2,)
            Standard normals ``n``: ``z = h(mu_bar_m) + L_m n`` with ``L_m L_m^T = H_m``.
        """
        a = int(action)
        if not 0 <= a < self.n_actions:
            raise ValueError(f"action: expected an index in [0, {self.n_actions}), got {action!r}")
        n = np.asarray(normals, dtype=float).reshape(2)
        mdp = self.for_belief(belief)
        if self.backend == "numpy":
            if belief.n_hypotheses != mdp.n_hypotheses:
                raise ValueError(f"belief: expected {mdp.n_hypotheses} hypotheses, got {belief.n_hypotheses}")
            noise = self.hold_noise if a == self.hold_action else None
            return sample_transition(
                self._ekf_numpy, belief, self.actions[a], float(u_hyp), n, self.entropy_floor, receiver_noise=noise
            )
        store = mdp.new_store(2)
        mdp.load(store, 0, belief)
        r = _kernels.belief_step(mdp._model, store, 0, a, 1, float(u_hyp), float(n[0]), float(n[1]))
        observed = bool(store.observed[1])
        return Transition(mdp.belief_at(store, 1), float(r), observed, store.z.copy() if observed else None)

    def generate(self, belief: GaussianMixtureBelief, action: int, rng: np.random.Generator) -> Transition:
        """Algorithm 2: sample ``(b', r)`` for ``action`` at ``belief`` with random numbers from ``rng``."""
        u = float(rng.random())
        return self.transition(belief, action, u, rng.standard_normal(2))


def require_compiled(mdp: BeliefMDP, policy: str) -> None:
    """Refuse a ``backend="numpy"`` MDP for a search, which runs the compiled Algorithm 2 only."""
    if mdp.backend != "numba":
        raise ValueError(
            f"mdp: the {policy} policy runs the compiled Algorithm 2 (backend='numba'), got backend={mdp.backend!r}"
        )


def sample_transition(
    ekf: MultiHypothesisEKF,
    belief: GaussianMixtureBelief,
    u: Array,
    u_hyp: float,
    normals: Array,
    entropy_floor: float = ENTROPY_FLOOR,
    receiver_noise: Array | None = None,
) -> Transition:
    """Algorithm 2 with the numpy EKF: the readable twin of the compiled :func:`._kernels.belief_step`.

    Parameters
    ----------
    ekf : MultiHypothesisEKF
        The updater (its ``backend`` is used as it is; :class:`BeliefMDP` passes a numpy one).
    belief : GaussianMixtureBelief
        ``b`` after ``belief.k`` steps.
    u : ndarray, shape (6,)
        Control ``(u_rot, u_trans)`` (rad, m).
    u_hyp : float
        Uniform in [0, 1): the hypothesis of eq. 25 is the first whose cumulative weight exceeds it.
    normals : ndarray, shape (2,)
        Standard normals ``n`` of the pixel noise: ``z = h(mu_bar_m) + L_m n``, ``L_m L_m^T = H_m``.
    entropy_floor : float
        Floor (nats) of eq. 27.
    receiver_noise : ndarray, shape (6, 6), optional
        The receiver's process noise of this step in place of ``Q``'s receiver block (a held
        step, :meth:`MultiHypothesisEKF.predict`).

    Returns
    -------
    Transition
        ``b'``, the reward, whether ``z`` was observed, and ``z``.
    """
    # Line 1: mu_bar^(m) and H^(m) of every hypothesis (Algorithm 1, lines 2-6).
    pred = ekf.predict(belief, u, receiver_noise)
    # Line 2, eq. 25: z ~ sum_m phi^(m) N(h(mu_bar^(m)), H^(m)), as m ~ phi, then z ~ N(h(mu_bar^(m)), H^(m)).
    m = min(int(np.searchsorted(np.cumsum(np.exp(belief.log_weights)), u_hyp, side="right")), belief.n_hypotheses - 1)
    z = None
    if pred.depth[m] > ekf.camera.min_depth:  # a sender behind the camera is not seen
        z_m = pred.z_hat[m] + np.linalg.cholesky(pred.S[m]) @ normals
        if ekf.camera.inside(z_m, pred.depth[m]):  # nor is a pixel outside the image
            z = z_m
    # Line 3: b' from u and z with Algorithm 1 (the prediction, weights unchanged, when z is missing).
    next_belief = ekf.update(belief, pred, z)
    # Line 4: the reward, eq. 27 (exactly 0 when z is missing: the entropy is unchanged).
    reward = log_entropy_reward(belief.entropy, next_belief.entropy, entropy_floor)
    return Transition(next_belief, reward, z is not None, z)
