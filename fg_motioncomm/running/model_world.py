"""The model world: the filter's own equations as a :class:`~fg_motioncomm.running.world.World`.

The model world samples from the filter's own equations (Sec. II): the receiver's transition
(eqs. 2, 5) plus ``Q_r, Q_t`` noise added to ``(omega, t)``, the sender's waypoint transition
plus ``Q_x`` noise, and pixel observations (eqs. 6-10) plus ``R`` noise; a sender behind the
camera or outside the image gives ``None``. The physics world lives in ``sim/`` and implements
the same protocol.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array, wrap_rotvec
from fg_motioncomm.models import Camera, message_via, observe, paper_camera, sender_displacement, transition
from fg_motioncomm.scenario import paper_Q, paper_R, perturbed_start


def sample_observation(s: ArrayLike, camera: Camera, R: ArrayLike, rng: np.random.Generator) -> Array | None:
    """Noisy pixel observation of state ``s`` (9,), or ``None`` when not visible.

    Visibility is decided on the noise-free projection; the noisy pixel is returned even if the
    noise pushes it a fraction of a pixel over the border, then clipped into the image.
    """
    z, depth = observe(np.asarray(s, dtype=float), camera)
    if not camera.inside(z, depth):
        return None
    z = z + rng.multivariate_normal(np.zeros(2), np.asarray(R, dtype=float))
    return np.clip(z, 0.0, [camera.width - 1e-6, camera.height - 1e-6])


@dataclass
class ModelWorld:
    """A world that is the filter's own model (``--world model``).

    Parameters
    ----------
    waypoints : ndarray, shape (M, n + 1, 3)
        Codebook waypoints (m).
    true_class : int
        Index of the class the sender flies.
    camera : Camera
    Q : ndarray, shape (9, 9)
        Process noise, additive on ``s``.
    R : ndarray, shape (2, 2)
        Pixel noise (px^2).
    start : ndarray, shape (6,), optional
        True start pose; drawn with :func:`~fg_motioncomm.scenario.perturbed_start` if omitted.
    message : tuple of int, optional
        A symbol stream: the class index of each symbol, the first being ``true_class`` (the class
        of the stationary execution); step ``k`` then follows
        :func:`~fg_motioncomm.models.sender.message_via`. ``None``: ``true_class`` repeated.
    steps_per_symbol : int
        ``R n``, steps per symbol of ``message`` (unused without one).
    """

    waypoints: Array
    true_class: int
    camera: Camera = field(default_factory=paper_camera)
    Q: Array = field(default_factory=paper_Q)
    R: Array = field(default_factory=paper_R)
    #: The receiver holds its start pose exactly in the stationary execution (:meth:`reset`).
    Q_hold: Array | None = None
    start: Array | None = None
    message: tuple[int, ...] | None = None
    steps_per_symbol: int = 0
    k: int = 0
    state: Array = field(default_factory=lambda: np.zeros(9))

    def reset(self, rng: np.random.Generator) -> list[Array | None]:
        """Draw the start and return the stationary execution's ``n + 1`` observations.

        The receiver holds its start pose; the sender visits its waypoints ``w[0..n]``, each
        with independent ``Q_x`` noise. The episode then starts with the sender at
        ``w[0] + N(0, Q_x)`` (step ``k = 0``, Sec. II-D).
        """
        w = np.asarray(self.waypoints, dtype=float)[self.true_class]
        r0 = perturbed_start(self.waypoints, rng) if self.start is None else np.asarray(self.start, dtype=float)
        Qx = np.asarray(self.Q, dtype=float)[6:9, 6:9]
        obs: list[Array | None] = []
        for j in range(w.shape[0]):
            x = w[j] + rng.multivariate_normal(np.zeros(3), Qx)
            obs.append(sample_observation(np.concatenate([r0, x]), self.camera, self.R, rng))
        self.state = np.concatenate([r0, w[0] + rng.multivariate_normal(np.zeros(3), Qx)])
        self.k = 0
        return obs

    def step(self, u: ArrayLike, rng: np.random.Generator) -> Array | None:
        """Apply ``u`` with process noise, then observe (the step order of Sec. II-B)."""
        noise = rng.multivariate_normal(np.zeros(9), np.asarray(self.Q, dtype=float))
        s = transition(self.state, u, self._displacement()) + noise
        s[0:3] = wrap_rotvec(s[0:3])[0]
        self.state = s
        self.k += 1
        return sample_observation(s, self.camera, self.R, rng)

    def hold(self, rng: np.random.Generator) -> Array | None:
        """The receiver holds still for one step while the sender flies its segment; then observe.

        The receiver's pose stays exactly where it is (the model world holds exactly, as in the
        stationary execution); the sender moves with its ``Q_x`` noise.
        """
        s = self.state.copy()
        noise = rng.multivariate_normal(np.zeros(3), np.asarray(self.Q, dtype=float)[6:9, 6:9])
        s[6:9] = s[6:9] + self._displacement() + noise
        self.state = s
        self.k += 1
        return sample_observation(s, self.camera, self.R, rng)

    def _displacement(self) -> Array:
        """The sender's displacement over step ``k + 1`` (3,) (m): its class's, or the message's."""
        if self.message is None:
            return sender_displacement(self.waypoints, self.k)[self.true_class]
        via = message_via(self.waypoints, self.message, self.steps_per_symbol, self.k)
        return via[-1] - via[0]

    def true_state(self) -> Array:
        """Current true state ``(omega, t, x)``, shape (9,)."""
        return self.state.copy()
