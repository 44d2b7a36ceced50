"""The estimator protocol: what the replay, the closed loop and the planners see of an estimator.

An estimator is stateful: it starts from a prior belief, takes one ``(u, z)`` step at a time and
can always export its current belief as a :class:`~fg_motioncomm.belief.GaussianMixtureBelief`
(for the EKF that *is* its state; for the iSAM2 estimator it is each graph's joint marginal of
the latest pose and sender position with its class weight).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF


@runtime_checkable
class Estimator(Protocol):
    """A running multi-hypothesis estimator."""

    name: str

    @property
    def belief(self) -> GaussianMixtureBelief:
        """Current belief after ``belief.k`` steps."""

    def step(self, u: ArrayLike, z: ArrayLike | None, receiver_noise: ArrayLike | None = None) -> GaussianMixtureBelief:
        """Apply control ``u`` (6,), then take observation ``z`` (2,) or ``None``; return the belief.

        ``receiver_noise`` (6, 6), when given, is this step's process noise of the receiver's pose
        in place of ``Q``'s receiver block (a step the receiver held).
        """

    def replace_belief(self, belief: GaussianMixtureBelief, origin: ArrayLike) -> None:
        """Carry on from ``belief`` at the same step; ``origin[i]`` is the old component new one ``i`` is, or -1."""


class EKFEstimator:
    """Stateful wrapper of the (functional) batched EKF of Algorithm 1.

    Parameters
    ----------
    ekf : MultiHypothesisEKF
    prior : GaussianMixtureBelief
    """

    name = "ekf"

    def __init__(self, ekf: MultiHypothesisEKF, prior: GaussianMixtureBelief) -> None:
        self.ekf = ekf
        self._belief = prior

    @property
    def belief(self) -> GaussianMixtureBelief:
        """Current belief."""
        return self._belief

    def step(self, u: ArrayLike, z: ArrayLike | None, receiver_noise: ArrayLike | None = None) -> GaussianMixtureBelief:
        """One step of Algorithm 1 (``receiver_noise``: :meth:`MultiHypothesisEKF.predict`)."""
        self._belief = self.ekf.step(self._belief, np.asarray(u, dtype=float), z, receiver_noise)
        return self._belief

    def replace_belief(self, belief: GaussianMixtureBelief, origin: ArrayLike | None = None) -> None:
        """Carry on from ``belief`` (the EKF's whole state is its belief; ``origin`` is not needed)."""
        if belief.k != self._belief.k:
            raise ValueError(f"replace_belief: expected a belief at step {self._belief.k}, got step {belief.k}")
        self._belief = belief
