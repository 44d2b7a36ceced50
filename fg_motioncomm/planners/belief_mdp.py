"""The belief-state MDP of Sec. V-A as a generative model: Algorithm 2 around the batched EKF.

A state is a Gaussian-mixture belief (eq. 23), an action a row of the control table (the paper's
35 lateral-step x yaw controls by default). :meth:`BeliefMDP.generate` samples ``(b', r)``:

1. predict every hypothesis with Algorithm 1 (lines 2-6);
2. sample ``z`` from the predicted mixture ``sum_m phi_m N(h(mu_bar_m), H_m)`` (eqs. 24-25);
3. if the sampled hypothesis puts its sender behind its camera, or ``z`` falls outside the image,
   the observation is *missing*, exactly as the real camera would report it: ``b'`` is the
   prediction with unchanged weights and the reward is 0; otherwise ``b'`` is Algorithm 1's
   update with ``z``;
4. ``r = log max(H(b), floor) - log max(H(b'), floor)`` (eq. 27, :mod:`.reward`).

The updater is the estimator's own (:class:`~fg_motioncomm.estimators.ekf.MultiHypothesisEKF`):
its camera, noise, clutter model and waypoint schedule, through the compiled kernels of
:mod:`fg_motioncomm.estimators._ekf_kernels`. The planners never look inside a belief; they
hand slots of a belief *store* (:class:`._kernels.BeliefStore`, arrays indexed by tree node)
to :func:`._kernels.belief_step`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import ENTROPY_FLOOR, GaussianMixtureBelief
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF, empty_prediction
from fg_motioncomm.geometry import Array
from fg_motioncomm.planners import _kernels
from fg_motioncomm.planners.base import action_table
from fg_motioncomm.scenario import paper_actions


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
    """

    ekf: MultiHypothesisEKF
    actions: Array = field(default_factory=paper_actions)
    entropy_floor: float = ENTROPY_FLOOR
    _model: _kernels.BeliefModel = field(init=False, repr=False)

    def __post_init__(self) -> None:
        acts = action_table(self.actions)
        object.__setattr__(self, "actions", acts)
        if not float(self.entropy_floor) > 0.0:
            raise ValueError(f"entropy_floor: must be positive, got {self.entropy_floor!r}")
        ekf = self.ekf
        n = ekf.waypoints.shape[1] - 1
        disp = np.ascontiguousarray(np.stack([ekf.displacement(j) for j in range(n + 1)]))  # row j(k)
        cam = ekf.camera
        model = _kernels.BeliefModel(
            actions=acts,
            disp=disp,
            Q=np.ascontiguousarray(ekf.Q),
            K=np.ascontiguousarray(cam.K),
            R_cb=np.ascontiguousarray(cam.R_cb),
            t_cb=np.ascontiguousarray(cam.t_cb),
            R=np.ascontiguousarray(ekf.R),
            min_depth=float(cam.min_depth),
            clutter_loglik=float(ekf.clutter_loglik),
            width=float(cam.width),
            height=float(cam.height),
            entropy_floor=float(self.entropy_floor),
            n=int(n),
        )
        object.__setattr__(self, "_model", model)

    @property
    def n_actions(self) -> int:
        """Number of actions ``A``."""
        return int(self.actions.shape[0])

    @property
    def n_hypotheses(self) -> int:
        """Number of hypotheses ``M``."""
        return self.ekf.n_hypotheses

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

    @staticmethod
    def belief_at(store: _kernels.BeliefStore, slot: int) -> GaussianMixtureBelief:
        """A copy of the belief in slot ``slot`` of ``store``."""
        return GaussianMixtureBelief.trusted(
            store.mean[slot].copy(), store.cov[slot].copy(), store.log_weights[slot].copy(), int(store.k[slot])
        )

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
        n0, n1 = (float(v) for v in np.asarray(normals, dtype=float).reshape(2))
        store = self.new_store(2)
        self.load(store, 0, belief)
        r = _kernels.belief_step(self._model, store, 0, a, 1, float(u_hyp), n0, n1)
        observed = bool(store.observed[1])
        return Transition(self.belief_at(store, 1), float(r), observed, store.z.copy() if observed else None)

    def generate(self, belief: GaussianMixtureBelief, action: int, rng: np.random.Generator) -> Transition:
        """Algorithm 2: sample ``(b', r)`` for ``action`` at ``belief`` with random numbers from ``rng``."""
        u = float(rng.random())
        return self.transition(belief, action, u, rng.standard_normal(2))
