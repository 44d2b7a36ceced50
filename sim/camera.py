"""Rendered camera frames (Sec. II-C, VI-A): what the receiver's forward camera sees of the sender.

A frame is rendered from the receiver's **true** camera pose with the scenario's intrinsics
(640 x 480, 80.1 x 64.5 deg field of view, ``fg_motioncomm.models.paper_camera``). What is in it:

1. **Background** (:class:`Background`): a panorama drawn once per episode and fixed in the
   trajectory frame, looked up per pixel by the ray's azimuth and elevation (``cv2.remap``), so
   it moves in the image when the receiver turns: sky with clouds, a tree line on the horizon,
   textured ground, and **distractors** (:data:`DISTRACTORS`): orange and red things of a
   field -- small traffic cones as orange as the sender, leaves, roofs, rust, brick and a sign of
   its hue but less saturated, near the detector's threshold -- so that the detector does report
   false detections, mostly when the sender is out of view or hidden.
2. **Sender** (:class:`QuadrotorModel`): a Hummingbird-sized quadrotor made of ellipsoids, each
   projected *exactly* (the image of an ellipsoid under a pinhole camera is the conic
   ``C* = P Q* P^T`` of its dual quadric), so its size shrinks with the true distance: an orange
   hub shell of 14 x 14 x 7 cm centred on the sender's position (the point the model's ``h(s)``
   projects), a dark battery under it, four dark arms in an X to motors at 0.17 m, four
   translucent rotor discs of 0.20 m. Its heading is drawn per episode, its tilt is the pymunk
   sender's. The hub is lit by the episode's sun (Lambert plus a specular highlight that
   desaturates a spot of it), drawn back to front with the other parts.
3. **Occluders** (:class:`Occluder`): two to three near objects per episode with parallax -- a
   post and leafy branches standing between the receiver's start region and the sender's plane
   -- that hide part or all of the sender from some viewpoints.
4. **Camera** (:class:`RenderParams`): scene illumination of the episode (overcast to sunny)
   with slow per-frame changes (clouds), white-balance error, auto-exposure (the gain that
   brings the frame's mean to a target, then an exposure time and analog gain), vignetting,
   motion blur along the sender's image velocity during the exposure (the receiver's yaw rate
   and attitude jitter, the sender's own velocity), optical blur, shot and read noise scaled by
   the analog gain, 8-bit clipping (a bright sky saturates).

Every random draw comes from the generator passed in (per episode: :meth:`Scene.generate`; per
frame: :meth:`FrameRenderer.render`), so the same seed reproduces frames bit for bit.

Pixel convention: pixel ``(i, j)`` (column, row) covers ``[i, i + 1) x [j, j + 1)`` of the
continuous image coordinates of the model, so its centre is at ``(i + 0.5, j + 0.5)`` and the
image is exactly ``[0, 640) x [0, 480)``, the model's "inside" (``Camera.inside``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike

from fg_motioncomm.geometry import Array, so3_exp
from fg_motioncomm.models import Camera, observe

#: Half width of the sender's orange hub (m): what the detector sees of it at the least.
HUB_RADIUS = 0.07
#: Distance of the motors from the sender's centre (m), a Hummingbird's.
ARM_LENGTH = 0.17
#: Rotor radius (m) (8 inch propellers).
ROTOR_RADIUS = 0.10
#: Sender hub colour (BGR, 0..1 albedo): an orange shell, chroma R - max(G, B) of 0.55.
HUB_BGR = (0.12, 0.38, 0.93)
#: Back-compatible name of the sender's visible radius (m).
SENDER_RADIUS = HUB_RADIUS

#: Longest motion-blur streak drawn (px). A sender that crosses the optical plane during the
#: exposure (depth near 0) gives a blur of tens of thousands of pixels from eq. 9's division by
#: the depth; beyond this length the streak is too faint for the detector anyway, and the cap keeps
#: the blur kernel (``_line_kernel``, size ~ length^2) small: uncapped, one frame asked for 4.4 GiB.
MAX_BLUR_PX = 200.0


@dataclass(frozen=True)
class Ellipsoid:
    """A solid ellipsoid ``{p : (p - c)^T A^-1 (p - c) <= 1}`` in the sender's body frame.

    Attributes
    ----------
    centre : ndarray, shape (3,)
        ``c`` (m), body frame (x forward, y left, z up).
    shape : ndarray, shape (3, 3)
        ``A = R diag(r)^2 R^T`` (m^2).
    bgr : tuple of float
        Albedo (0..1) per channel.
    alpha : float
        Opacity (a spinning rotor is translucent).
    lit : bool
        Shaded per pixel (Lambert + specular) instead of a flat colour.
    """

    centre: Array
    shape: Array
    bgr: tuple[float, float, float]
    alpha: float = 1.0
    lit: bool = False

    @classmethod
    def make(
        cls, centre: ArrayLike, radii: ArrayLike, bgr: tuple[float, float, float], yaw: float = 0.0, **kw: object
    ) -> Ellipsoid:
        """Ellipsoid of semi-axes ``radii`` (3,) (m) turned by ``yaw`` (rad) about body z."""
        R = so3_exp([0.0, 0.0, yaw])
        A = R @ np.diag(np.square(np.asarray(radii, dtype=float))) @ R.T
        return cls(np.asarray(centre, dtype=float), A, bgr, **kw)  # type: ignore[arg-type]


@dataclass(frozen=True)
class QuadrotorModel:
    """The sender's appearance: ellipsoids in its body frame; the first one is the orange hub.

    Parameters
    ----------
    parts : tuple of Ellipsoid
    """

    parts: tuple[Ellipsoid, ...]

    @classmethod
    def hummingbird(cls) -> QuadrotorModel:
        """Hub, battery, four arms (X), motors and rotor discs of an AscTec Hummingbird's size."""
        dark, grey, rotor = (0.10, 0.10, 0.11), (0.22, 0.22, 0.24), (0.30, 0.30, 0.32)
        parts = [
            Ellipsoid.make([0, 0, 0], [HUB_RADIUS, HUB_RADIUS, 0.035], HUB_BGR, lit=True),
            Ellipsoid.make([0, 0, -0.045], [0.055, 0.028, 0.017], grey),
        ]
        for i in range(4):
            a = math.radians(45.0 + 90.0 * i)
            d = np.array([math.cos(a), math.sin(a), 0.0])
            # an arm from the hub's rim (0.06 m) to the motor
            arm = (ARM_LENGTH - 0.06) / 2
            parts.append(Ellipsoid.make(d * (ARM_LENGTH - arm), [arm, 0.008, 0.008], dark, yaw=a))
            parts.append(Ellipsoid.make(d * ARM_LENGTH + [0, 0, 0.01], [0.014, 0.014, 0.022], dark))
            disc = [ROTOR_RADIUS, ROTOR_RADIUS, 0.003]
            parts.append(Ellipsoid.make(d * ARM_LENGTH + [0, 0, 0.035], disc, rotor, alpha=0.35))
        return cls(tuple(parts))


@dataclass(frozen=True)
class RenderParams:
    """How frames are rendered (per-episode draws in :meth:`Scene.generate`, per frame in ``render``).

    Parameters
    ----------
    illumination_range : tuple of float
        Per-episode scene illumination (uniform; 1 = a bright overcast day).
    cloud_sd : float
        Per-frame relative change of the illumination (clouds passing), Gaussian sd.
    white_balance_sd : float
        Per-episode relative error of the blue and red channel gains, Gaussian sd.
    exposure_target : float
        Mean grey level auto-exposure aims at (0..255).
    gain_range : tuple of float
        Per-frame jitter of the auto-exposure's result (uniform factor).
    exposure_s : tuple of float
        Exposure time at illumination 1, and its upper limit (s); darker scenes expose longer,
        then raise the analog gain.
    attitude_jitter_dps : float
        Roll/pitch rate jitter of a hovering multirotor during the exposure (deg/s, Gaussian sd
        per axis), added to the receiver's actual yaw rate.
    vignetting : float
        Relative brightness loss at the image corners.
    distortion_sd : float
        Per-episode residual radial distortion ``k1`` left after the user's calibration
        (Gaussian sd; ``x_d = x (1 + k1 r^2)`` in normalised coordinates).
    bayer : bool
        Sample the image through an RGGB Bayer mosaic and demosaic it (``cv2.cvtColor``).
    blur_sigma : float
        Optical blur (px); 0 disables it.
    noise_sd : float
        Read noise (grey levels) at analog gain 1; 0 disables all pixel noise.
    shot_noise : float
        Shot noise variance per grey level of signal (grey levels), at analog gain 1.
    specular : float
        Strength of the hub's specular highlight (0..1).
    clutter : bool
        Draw the orange and red :data:`DISTRACTORS` into the panorama.
    occluders : tuple of int
        Range (inclusive) of the number of near occluders per episode.
    panorama_size : tuple of int
        Background panorama ``(height, width)`` (px) covering 180 x 360 deg.
    """

    illumination_range: tuple[float, float] = (0.55, 1.35)
    cloud_sd: float = 0.06
    white_balance_sd: float = 0.04
    exposure_target: float = 118.0
    gain_range: tuple[float, float] = (0.92, 1.08)
    exposure_s: tuple[float, float] = (0.008, 0.03)
    attitude_jitter_dps: float = 3.0
    vignetting: float = 0.25
    distortion_sd: float = 0.01
    bayer: bool = True
    blur_sigma: float = 0.6
    noise_sd: float = 2.0
    shot_noise: float = 0.06
    specular: float = 0.6
    clutter: bool = True
    occluders: tuple[int, int] = (2, 3)
    panorama_size: tuple[int, int] = (1024, 2048)

    def __post_init__(self) -> None:
        if self.noise_sd < 0.0 or self.blur_sigma < 0.0 or self.shot_noise < 0.0:
            raise ValueError("RenderParams: noise_sd, shot_noise and blur_sigma must be >= 0")
        lo, hi = self.occluders
        if not 0 <= lo <= hi:
            raise ValueError(f"RenderParams.occluders: expected 0 <= low <= high, got {(lo, hi)}")

    @classmethod
    def clean(cls) -> RenderParams:
        """No clutter, occluders, noise, blur or lighting changes (tests of the geometry)."""
        return cls(
            illumination_range=(1.0, 1.0), cloud_sd=0.0, white_balance_sd=0.0, gain_range=(1.0, 1.0),
            attitude_jitter_dps=0.0, vignetting=0.0, distortion_sd=0.0, bayer=False, blur_sigma=0.0, noise_sd=0.0,
            shot_noise=0.0, specular=0.0, clutter=False, occluders=(0, 0),
        )  # fmt: skip


def _fractal(rng: np.random.Generator, shape: tuple[int, int], base: int, octaves: int) -> Array:
    """Multi-octave value noise of ``shape`` (h, w), zero mean, unit-ish spread, wrapping in x."""
    h, w = shape
    out = np.zeros(shape, dtype=np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        gx = base * 2**o
        gy = max(2, gx * h // w)
        g = rng.standard_normal((gy, gx)).astype(np.float32)
        # three periods side by side, keep the middle one: periodic in azimuth, no seam
        up = cv2.resize(np.tile(g, (1, 3)), (3 * w, h), interpolation=cv2.INTER_CUBIC)
        out += amp * up[:, w : 2 * w]
        total += amp
        amp *= 0.5
    return out / total


#: Distractor kinds: (name, BGR albedo 0..1, angular radius range (deg), count range per panorama).
#: Look-alikes are as orange and saturated as the sender's hub but smaller than it at 4 m; the
#: others are of the sender's hue at a lower saturation, near the detector's threshold, so that
#: lighting, white balance and noise let parts of them through now and then.
DISTRACTORS = (
    ("cone", (0.10, 0.40, 0.95), (0.2, 0.45), (0, 1)),
    ("leaves", (0.22, 0.36, 0.66), (0.15, 0.35), (1, 4)),
    ("roof", (0.38, 0.45, 0.70), (0.6, 1.5), (0, 2)),
    ("rust", (0.32, 0.38, 0.58), (0.4, 1.2), (0, 2)),
    ("brick", (0.34, 0.35, 0.62), (0.5, 1.5), (0, 2)),
    ("sign", (0.15, 0.12, 0.80), (0.4, 1.0), (0, 1)),
)


@dataclass(frozen=True, eq=False)
class Background:
    """A panorama fixed in the trajectory frame, looked up by a ray's azimuth and elevation.

    Attributes
    ----------
    panorama : ndarray, shape (H, W, 3), float32
        Linear BGR radiance at illumination 1 (0..1 albedo x 215); column = azimuth from -pi
        (left edge) to pi, row = elevation from +pi/2 (top) to -pi/2.
    distractors : ndarray, shape (D, 3)
        Azimuth (rad), elevation (rad) and angular radius (rad) of each distractor drawn in it.
    """

    panorama: Array
    distractors: Array = field(default_factory=lambda: np.zeros((0, 3)))

    @classmethod
    def generate(
        cls, rng: np.random.Generator, size: tuple[int, int] = (1024, 2048), clutter: bool = False
    ) -> Background:
        """Draw a new panorama (sky, clouds, tree line, textured ground and, with ``clutter``, the
        :data:`DISTRACTORS`) from ``rng``."""
        h, w = size
        el = (0.5 - (np.arange(h, dtype=np.float32) + 0.5) / h) * np.float32(math.pi)  # (h,)
        up = np.clip(el / (math.pi / 2), 0.0, 1.0)[:, None, None] ** 0.5
        horizon_sky = np.array([215.0, 205.0, 195.0], dtype=np.float32)
        zenith = np.array([205.0, 160.0, 120.0], dtype=np.float32)
        sky = horizon_sky * (1 - up) + zenith * up
        clouds = np.clip((_fractal(rng, (h, w), 6, 5) - 0.15) * 2.5, 0.0, 1.0)[:, :, None]
        sky = sky * (1 - 0.6 * clouds) + np.float32(250.0) * 0.6 * clouds
        tex = _fractal(rng, (h, w), 16, 7)[:, :, None]
        soil = _fractal(rng, (h, w), 4, 3)[:, :, None]
        ground = np.array([80.0, 100.0, 95.0], dtype=np.float32) + 28.0 * tex
        ground = ground + soil * np.array([-10.0, -5.0, 6.0], dtype=np.float32)
        profile = np.radians(1.5 + 3.0 * np.clip(_fractal(rng, (2, w), 24, 4)[0] + 0.5, 0.0, 1.5))  # (w,)
        trees = (el[:, None] >= 0) & (el[:, None] < profile[None, :])
        tree_col = np.array([50.0, 72.0, 58.0], dtype=np.float32) + 12.0 * tex
        pano = np.where((el >= 0)[:, None, None], sky, ground)
        pano = np.ascontiguousarray(np.where(trees[:, :, None], tree_col, pano), dtype=np.float32)
        kinds = [k for k in DISTRACTORS for _ in range(int(rng.integers(k[3][0], k[3][1] + 1)))] if clutter else []
        rows = []
        px_per_rad = w / (2 * math.pi)
        for _, bgr, rad_deg, _ in kinds:
            az = rng.uniform(-math.pi, math.pi)
            elev = math.radians(rng.uniform(-22.0, 9.0))
            rad = math.radians(rng.uniform(*rad_deg))
            aspect = rng.uniform(0.6, 1.5)
            col = np.array(bgr, dtype=np.float32) * np.float32(215.0 * rng.uniform(0.75, 1.1))
            cx = (az / (2 * math.pi) + 0.5) * w
            cy = (0.5 - elev / math.pi) * h
            axes = (max(1, round(rad * px_per_rad * aspect)), max(1, round(rad * px_per_rad)))
            # drawn at three azimuth periods so a distractor on the seam wraps
            for shift in (-w, 0, w):
                cv2.ellipse(
                    pano, (round(cx + shift), round(cy)), axes, rng.uniform(0, 180) if shift == -w else 0.0,
                    0, 360, col.tolist(), -1, cv2.LINE_AA,
                )  # fmt: skip
            rows.append((az, elev, rad))
        return cls(np.clip(pano, 0.0, 255.0).astype(np.float32), np.array(rows, dtype=float).reshape(-1, 3))

    def view(self, R_wc: ArrayLike, rays_cam: Array, shape: tuple[int, int]) -> Array:
        """The background seen by a camera of orientation ``R_wc`` (camera -> trajectory frame).

        The panorama coordinates of the rays are computed on the coarse grid ``rays_cam`` and
        interpolated to every pixel (they are smooth: azimuth is taken relative to the optical
        axis' heading, so it does not jump at +-pi inside the image; ``cv2.BORDER_WRAP``
        handles the seam).

        Parameters
        ----------
        R_wc : array-like, shape (3, 3)
        rays_cam : ndarray, shape (3, h, w)
            Camera-frame rays of a coarse grid spanning the image's corners (see :func:`pixel_rays`).
        shape : tuple of int
            Image ``(H, W)``.

        Returns
        -------
        ndarray, shape (H, W, 3), float32
        """
        R_wc = np.asarray(R_wc, dtype=float)
        axis = R_wc[:, 2]
        heading = math.atan2(axis[1], axis[0]) if math.hypot(axis[0], axis[1]) > 1e-9 else 0.0
        R = (so3_exp([0.0, 0.0, -heading]) @ R_wc).astype(np.float32)
        d = np.tensordot(R, rays_cam, axes=1)
        az = np.arctan2(d[1], d[0]) + np.float32(heading)
        el = np.arctan2(d[2], np.hypot(d[0], d[1]))
        ph, pw = self.panorama.shape[:2]
        H, W = shape
        map_x = cv2.resize(((az / np.float32(2 * math.pi) + 0.5) * pw - 0.5).astype(np.float32), (W, H))
        map_y = cv2.resize(((0.5 - el / np.float32(math.pi)) * ph - 0.5).astype(np.float32), (W, H))
        return cv2.remap(self.panorama, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


@dataclass(frozen=True)
class Occluder:
    """A near object that can hide the sender: spheres in the trajectory frame.

    Attributes
    ----------
    kind : str
        ``"post"`` or ``"branch"``.
    centres : ndarray, shape (P, 3)
        Sphere centres (m).
    radii : ndarray, shape (P,)
        Sphere radii (m) (a post is a column of overlapping spheres).
    bgr : tuple of float
        Albedo (0..1).
    """

    kind: str
    centres: Array
    radii: Array
    bgr: tuple[float, float, float]

    @classmethod
    def generate(cls, rng: np.random.Generator, centroid: Array) -> Occluder:
        """A post or a branch 0.8-2.4 m from the trajectory's centroid towards the start region
        (bearing 15-75 deg either side of the plane's normal, where the receiver starts)."""
        beta = (1.0 if rng.uniform() < 0.5 else -1.0) * math.radians(rng.uniform(15.0, 75.0))
        d = rng.uniform(0.8, 2.4)
        x = centroid[0] - d * math.cos(beta)
        y = centroid[1] - d * math.sin(beta)
        if rng.uniform() < 0.4:
            r = rng.uniform(0.02, 0.04)
            top = centroid[2] + rng.uniform(0.0, 1.8)
            z = np.arange(centroid[2] - 2.5, top, r)
            pts = np.stack([np.full_like(z, x), np.full_like(z, y), z], axis=1)
            return cls("post", pts, np.full(z.shape, r), (0.32, 0.36, 0.40))
        base = np.array([x, y, centroid[2] + rng.uniform(-0.9, 1.2)])
        n = int(rng.integers(8, 20))
        pts = base + rng.normal(0.0, 1.0, (n, 3)) * np.array([0.05, 0.18, 0.12])
        green = rng.uniform(0.8, 1.1)
        return cls("branch", pts, rng.uniform(0.025, 0.05, n), (0.12 * green, 0.30 * green, 0.18 * green))


@dataclass(frozen=True, eq=False)
class Scene:
    """What is fixed during an episode: background, occluders, lighting, the sender's heading.

    Attributes
    ----------
    background : Background
    occluders : tuple of Occluder
    sun : ndarray, shape (3,)
        Unit vector towards the sun, trajectory frame.
    illumination : float
        Scene illumination (1 = bright overcast).
    white_balance : ndarray, shape (3,)
        Channel gains (B, G, R) of the camera's white-balance error.
    sender_heading : float
        Yaw of the sender's body in the trajectory frame (rad).
    distortion : float
        Residual radial distortion ``k1`` of the episode's camera.
    """

    background: Background
    occluders: tuple[Occluder, ...]
    sun: Array
    illumination: float
    white_balance: Array
    sender_heading: float
    distortion: float = 0.0

    @classmethod
    def generate(
        cls, rng: np.random.Generator, params: RenderParams | None = None, centroid: ArrayLike = (0.0, 0.0, 0.2)
    ) -> Scene:
        """Draw a scene around the trajectory ``centroid`` (3,) (m) from ``rng``."""
        p = RenderParams() if params is None else params
        background = Background.generate(rng, p.panorama_size, p.clutter)
        c = np.asarray(centroid, dtype=float)
        n_occ = int(rng.integers(p.occluders[0], p.occluders[1] + 1))
        occluders = tuple(Occluder.generate(rng, c) for _ in range(n_occ))
        az, el = rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(15.0, 70.0))
        sun = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        illumination = float(rng.uniform(*p.illumination_range))
        wb = np.array([1.0 + rng.normal(0.0, p.white_balance_sd), 1.0, 1.0 + rng.normal(0.0, p.white_balance_sd)])
        heading = float(rng.uniform(-math.pi, math.pi))
        k1 = float(rng.normal(0.0, p.distortion_sd)) if p.distortion_sd > 0 else 0.0
        return cls(background, occluders, sun, illumination, wb, heading, k1)


def pixel_rays(camera: Camera, step: int = 8) -> Array:
    """Camera-frame rays ``K^-1 (u, v, 1)`` on a coarse grid, shape (3, h, w), float32.

    The grid has ``W / step`` x ``H / step`` cells whose nodes are placed so that
    ``cv2.resize`` (INTER_LINEAR, half-pixel centres) of a node array to ``(H, W)`` gives the
    value at each pixel centre ``(i + 0.5, j + 0.5)`` exactly for functions linear in the pixel.
    """
    w, h = camera.width // step, camera.height // step
    # cv2.resize maps destination pixel centre x_d + 0.5 to source (x_d + 0.5) * w / W - 0.5
    us = (np.arange(w) + 0.5) * camera.width / w
    vs = (np.arange(h) + 0.5) * camera.height / h
    uu, vv = np.meshgrid(us, vs)
    pix = np.stack([uu, vv, np.ones_like(uu)])
    return np.tensordot(np.linalg.inv(camera.K), pix, axes=1).astype(np.float32)


@dataclass(frozen=True)
class Motion:
    """What moves during the exposure of a frame (for motion blur).

    Attributes
    ----------
    receiver_rate : ndarray, shape (3,)
        Body angular velocity of the receiver (rad/s), body axes.
    receiver_velocity : ndarray, shape (3,)
        Receiver velocity (m/s), trajectory frame.
    sender_velocity : ndarray, shape (3,)
        Sender velocity (m/s), trajectory frame.
    sender_tilt : ndarray, shape (3,)
        Rotation vector of the sender's tilt (rad), trajectory frame.
    """

    receiver_rate: Array = field(default_factory=lambda: np.zeros(3))
    receiver_velocity: Array = field(default_factory=lambda: np.zeros(3))
    sender_velocity: Array = field(default_factory=lambda: np.zeros(3))
    sender_tilt: Array = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True, eq=False)
class Frame:
    """One rendered frame and the truth it was rendered from.

    Attributes
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR.
    z_true : ndarray, shape (2,)
        True projection ``h(s)`` of the sender's centre (px); meaningless when behind.
    depth : float
        Camera depth of the sender (m); ``<= camera.min_depth`` means behind the camera.
    radius_px : float
        Half width of the sender's hub in the image, ``f_x * HUB_RADIUS / depth`` (px); 0 when behind.
    visibility : str
        ``"full"`` (the whole hub inside the image), ``"clipped"`` (centre inside, hub cut by
        the border), ``"out"`` (centre outside the image, a part of the sender may show) or
        ``"behind"``.
    occluded : bool
        Whether an occluder's image overlaps the sender's hub (it may hide part or all of it).
    blur_px : float
        Length of the motion blur of the sender during the exposure (px).
    exposure : tuple of float
        Exposure time (s) and analog gain of the frame.
    """

    image: np.ndarray
    z_true: Array
    depth: float
    radius_px: float
    visibility: str
    occluded: bool = False
    blur_px: float = 0.0
    exposure: tuple[float, float] = (0.0, 1.0)

    @property
    def observable(self) -> bool:
        """Whether the model would observe the sender (``Camera.inside`` of the true projection)."""
        return self.visibility in ("full", "clipped")


def classify(z: ArrayLike, depth: float, radius_px: float, camera: Camera) -> str:
    """Visibility class of a hub of ``radius_px`` at pixel ``z`` (2,) and ``depth`` (m), see :class:`Frame`."""
    z = np.asarray(z, dtype=float)
    if not depth > camera.min_depth or not np.all(np.isfinite(z)):
        return "behind"
    if not bool(camera.inside(z, depth)):
        return "out"
    r = radius_px
    if z[0] - r >= 0.0 and z[0] + r <= camera.width and z[1] - r >= 0.0 and z[1] + r <= camera.height:
        return "full"
    return "clipped"


def project_ellipsoid(P: Array, centre: Array, shape: Array) -> tuple[Array, Array] | None:
    """Image ellipse of an ellipsoid: centre (2,) and shape ``E`` (2, 2) of ``(x - m)^T E^-1 (x - m) <= 1``.

    Parameters
    ----------
    P : ndarray, shape (3, 4)
        Camera matrix ``K [R | t]`` (world -> pixels).
    centre : ndarray, shape (3,)
        Ellipsoid centre (m), world frame.
    shape : ndarray, shape (3, 3)
        ``A`` of ``(p - c)^T A^-1 (p - c) <= 1`` (m^2), world frame.

    Returns
    -------
    (m, E) or None
        ``None`` when the ellipsoid is not wholly in front of the camera.
    """
    Qd = np.empty((4, 4))
    Qd[:3, :3] = shape - np.outer(centre, centre)
    Qd[:3, 3] = -centre
    Qd[3, :3] = -centre
    Qd[3, 3] = -1.0
    C = P @ Qd @ P.T  # dual conic, up to scale
    if not C[2, 2] < 0.0:  # the camera centre is inside or beyond the silhouette's horizon
        return None
    C = C / -C[2, 2]
    m = -C[0:2, 2]
    E = C[0:2, 0:2] + np.outer(m, m)
    if np.linalg.det(E) <= 0.0 or E[0, 0] <= 0.0:
        return None
    return m, E


def _draw_ellipse(
    img: Array, m: Array, E: Array, colour: Array | None, alpha: float, shade: tuple[Array, float] | None = None
) -> Array | None:
    """Blend an anti-aliased ellipse into ``img`` (H, W, 3) float32 in place.

    ``shade = (light_cam, specular)``: per-pixel Lambert and specular shading of a lit part
    (normals of the ellipsoid's silhouette approximated by the ellipse's). Returns the coverage
    (h, w) over the image-clipped bounding box, or ``None`` if nothing is drawn.
    """
    H, W = img.shape[:2]
    ru, rv = math.sqrt(E[0, 0]), math.sqrt(E[1, 1])
    i0, i1 = max(int(math.floor(m[0] - ru - 1)), 0), min(int(math.ceil(m[0] + ru + 1)), W)
    j0, j1 = max(int(math.floor(m[1] - rv - 1)), 0), min(int(math.ceil(m[1] + rv + 1)), H)
    if i0 >= i1 or j0 >= j1:
        return None
    Ei = np.linalg.inv(E)
    yy, xx = np.mgrid[j0:j1, i0:i1].astype(np.float64) + 0.5
    dx, dy = xx - m[0], yy - m[1]
    gx, gy = Ei[0, 0] * dx + Ei[0, 1] * dy, Ei[1, 0] * dx + Ei[1, 1] * dy
    q2 = dx * gx + dy * gy
    q = np.sqrt(np.maximum(q2, 1e-12))
    grad = np.hypot(gx, gy) / q  # |grad q| (1/px): first-order distance to the rim = (1 - q) / |grad q|
    cover = np.clip((1.0 - q) / np.maximum(grad, 1e-9) + 0.5, 0.0, 1.0)
    # a part thinner than a pixel covers it only partly: cap by the ellipse's width across
    cover = cover * min(1.0, 2.0 / math.sqrt(max(np.linalg.eigvalsh(Ei).max(), 1e-12)))
    a = (alpha * cover)[:, :, None].astype(np.float32)
    patch = img[j0:j1, i0:i1]
    if shade is None:
        assert colour is not None
        patch[:] = a * colour + (1.0 - a) * patch
        return cover
    light, spec = shade
    # silhouette normal: in the ellipse's own disc coordinates, n = (x, y, sqrt(1 - r^2)) towards the camera
    L = np.linalg.cholesky(Ei)  # Ei = L L^T: the disc coordinates of a pixel are L^T (x - m)
    du = L[0, 0] * dx + L[1, 0] * dy
    dv = L[1, 1] * dy + L[0, 1] * dx
    nz = np.sqrt(np.clip(1.0 - du * du - dv * dv, 0.0, 1.0))
    # camera frame: x right, y down, z forward; a normal facing the camera has -z
    ndotl = np.clip(du * light[0] + dv * light[1] - nz * light[2], 0.0, 1.0)
    half = np.array([light[0], light[1], light[2] - 1.0])
    half /= max(np.linalg.norm(half), 1e-9)
    ndoth = np.clip(du * half[0] + dv * half[1] - nz * half[2], 0.0, 1.0)
    assert colour is not None
    diffuse = (0.55 + 0.6 * ndotl)[:, :, None] * colour  # skylight + sun
    highlight = (spec * ndoth**30)[:, :, None] * np.float32(230.0)
    col = (diffuse + highlight).astype(np.float32)
    patch[:] = a * col + (1.0 - a) * patch
    return cover


@dataclass(eq=False)
class FrameRenderer:
    """Renders frames of one camera in one scene.

    Parameters
    ----------
    camera : Camera
    scene : Scene or Background
        A bare :class:`Background` is wrapped in a scene without occluders, sun from above.
    params : RenderParams
    model : QuadrotorModel
    """

    camera: Camera
    scene: Scene | Background
    params: RenderParams = field(default_factory=RenderParams)
    model: QuadrotorModel = field(default_factory=QuadrotorModel.hummingbird)
    _rays: Array = field(init=False, repr=False)
    _vignette: Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if isinstance(self.scene, Background):
            self.scene = Scene(self.scene, (), np.array([0.3, 0.2, 0.93]) / 1.0, 1.0, np.ones(3), 0.0)
        self._rays = pixel_rays(self.camera)
        cam = self.camera
        yy, xx = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float32) + np.float32(0.5)
        r2 = ((xx - cam.width / 2) ** 2 + (yy - cam.height / 2) ** 2) / ((cam.width / 2) ** 2 + (cam.height / 2) ** 2)
        self._vignette = (1.0 - self.params.vignetting * r2)[:, :, None].astype(np.float32)

    def render(self, s: ArrayLike, rng: np.random.Generator, motion: Motion | None = None) -> Frame:
        """Render the frame of joint state ``s = (omega, t, x)`` (9,) (rad, m, m).

        Parameters
        ----------
        s : array-like, shape (9,)
            True receiver pose and sender position.
        rng : numpy.random.Generator
            The frame's illumination change, exposure jitter, attitude jitter and pixel noise.
        motion : Motion, optional
            Velocities during the exposure and the sender's tilt; at rest and level if omitted.
        """
        s = np.asarray(s, dtype=float)
        cam, p = self.camera, self.params
        scene = self.scene
        assert isinstance(scene, Scene)
        motion = Motion() if motion is None else motion
        R_wb = so3_exp(s[0:3])
        R_wc = R_wb @ cam.R_cb
        t_wc = s[3:6] + R_wb @ cam.t_cb
        P = cam.K @ np.hstack([R_wc.T, (-R_wc.T @ t_wc)[:, None]])
        illum = scene.illumination
        if p.cloud_sd > 0:
            illum *= max(0.2, 1.0 + rng.normal(0.0, p.cloud_sd))
        img = self.background_view(R_wc)
        z, depth = observe(s, cam)
        depth = float(depth)
        radius = cam.K[0, 0] * HUB_RADIUS / depth if depth > cam.min_depth else 0.0
        x = s[6:9]
        occ_near, occ_far = [], []
        for occ in scene.occluders:
            for c, r in zip(occ.centres, occ.radii, strict=True):
                d_c = float(R_wc[:, 2] @ (c - t_wc))
                if d_c <= cam.min_depth + r:
                    continue
                (occ_near if d_c < depth else occ_far).append((d_c, c, r, occ.bgr))
        occluded = False
        for _, c, r, bgr in sorted(occ_far, key=lambda e: -e[0]):
            self._sphere(img, P, c, r, bgr)
        if radius > 0.0 and np.all(np.isfinite(z)):
            self._sender(img, P, R_wc, t_wc, x, motion.sender_tilt)
        for _, c, r, bgr in sorted(occ_near, key=lambda e: -e[0]):
            drawn = self._sphere(img, P, c, r, bgr)
            if drawn is not None and radius > 0.0:
                m, rr = drawn
                occluded |= bool(np.hypot(*(m - z)) < rr + radius)
        img *= np.float32(illum)
        img *= np.asarray(scene.white_balance, dtype=np.float32)
        img *= self._vignette
        # auto-exposure: the gain that brings the mean grey level to the target, with jitter
        mean = float(img.mean())
        gain = p.exposure_target / max(mean, 1.0) * float(rng.uniform(*p.gain_range))
        t_exp = min(p.exposure_s[0] * gain, p.exposure_s[1])
        analog = max(1.0, gain * p.exposure_s[0] / t_exp)
        img *= np.float32(gain)
        blur = self._blur_vector(motion, R_wc, t_wc, x, z, depth, t_exp, rng) if radius > 0 else np.zeros(2)
        blur_len = float(np.hypot(*blur))
        if blur_len >= 0.5:
            img = cv2.filter2D(img, -1, _line_kernel(blur))
        if p.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), p.blur_sigma)
        if scene.distortion != 0.0:
            map_x, map_y = self._distortion_maps(scene.distortion)
            img = cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        if p.bayer:
            img = _bayer(img)
        if p.noise_sd > 0:
            var = (p.noise_sd * analog) ** 2 + p.shot_noise * analog * np.maximum(img, 0.0)
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.sqrt(var)
        image = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        vis = classify(z, depth, radius, cam)
        return Frame(image, np.asarray(z, dtype=float), depth, float(radius), vis, occluded, blur_len, (t_exp, analog))

    def _distortion_maps(self, k1: float) -> tuple[Array, Array]:
        """``cv2.remap`` maps of the residual distortion: image pixel -> undistorted pixel (cached)."""
        if getattr(self, "_dist_cache", (None,))[0] != k1:
            cam = self.camera
            yy, xx = np.mgrid[0 : cam.height, 0 : cam.width].astype(np.float64) + 0.5
            xn = (xx - cam.K[0, 2]) / cam.K[0, 0]
            yn = (yy - cam.K[1, 2]) / cam.K[1, 1]
            # invert x_d = x (1 + k1 r^2) by fixed-point iteration: where does pixel (xx, yy) come from?
            xu, yu = xn.copy(), yn.copy()
            for _ in range(4):
                f = 1.0 + k1 * (xu * xu + yu * yu)
                xu, yu = xn / f, yn / f
            map_x = (xu * cam.K[0, 0] + cam.K[0, 2] - 0.5).astype(np.float32)
            map_y = (yu * cam.K[1, 1] + cam.K[1, 2] - 0.5).astype(np.float32)
            self._dist_cache = (k1, (map_x, map_y))
        return self._dist_cache[1]

    def background_view(self, R_wc: Array) -> Array:
        """The background of a camera of orientation ``R_wc`` (3, 3): (H, W, 3) float32."""
        cam = self.camera
        assert isinstance(self.scene, Scene)
        return self.scene.background.view(R_wc, self._rays, (cam.height, cam.width))

    def _sphere(self, img: Array, P: Array, c: Array, r: float, bgr: tuple) -> tuple[Array, float] | None:
        ell = project_ellipsoid(P, c, np.eye(3) * r * r)
        if ell is None:
            return None
        m, E = ell
        if _draw_ellipse(img, m, E, np.asarray(bgr, dtype=np.float32) * np.float32(215.0), 1.0) is None:
            return None
        return m, math.sqrt(max(np.linalg.eigvalsh(E).max(), 0.0))

    def _sender(self, img: Array, P: Array, R_wc: Array, t_wc: Array, x: Array, tilt: Array) -> None:
        """Draw the quadrotor's parts back to front, the hub lit by the sun."""
        scene = self.scene
        assert isinstance(scene, Scene)
        R_ws = so3_exp(np.asarray(tilt, dtype=float)) @ so3_exp([0.0, 0.0, scene.sender_heading])
        light_cam = R_wc.T @ scene.sun
        parts = []
        for part in self.model.parts:
            c = x + R_ws @ part.centre
            parts.append((float(R_wc[:, 2] @ (c - t_wc)), c, R_ws @ part.shape @ R_ws.T, part))
        for _, c, A, part in sorted(parts, key=lambda e: -e[0]):
            ell = project_ellipsoid(P, c, A)
            if ell is None:
                continue
            colour = np.asarray(part.bgr, dtype=np.float32) * np.float32(215.0)
            shade = (light_cam, self.params.specular) if part.lit else None
            _draw_ellipse(img, ell[0], ell[1], colour, part.alpha, shade)

    def _blur_vector(
        self, motion: Motion, R_wc: Array, t_wc: Array, x: Array, z: Array, depth: float, t_exp: float,
        rng: np.random.Generator,
    ) -> Array:  # fmt: skip
        """Image displacement (2,) (px) of the sender during the exposure."""
        cam, p = self.camera, self.params
        omega_b = np.asarray(motion.receiver_rate, dtype=float).copy()
        if p.attitude_jitter_dps > 0:
            omega_b[0:2] += np.radians(rng.normal(0.0, p.attitude_jitter_dps, size=2))
        # camera-frame angular velocity; a point p_c moves as dp_c/dt = -w x p_c - R^T v_rel
        w_c = cam.R_cb.T @ omega_b
        p_c = R_wc.T @ (x - t_wc)
        v_rel = R_wc.T @ (np.asarray(motion.sender_velocity) - np.asarray(motion.receiver_velocity))
        dp = -np.cross(w_c, p_c) + v_rel
        f = cam.K[0, 0], cam.K[1, 1]
        du = f[0] * (dp[0] * p_c[2] - p_c[0] * dp[2]) / p_c[2] ** 2
        dv = f[1] * (dp[1] * p_c[2] - p_c[1] * dp[2]) / p_c[2] ** 2
        blur = np.array([du, dv]) * t_exp
        length = float(np.hypot(*blur))
        if not np.isfinite(length):
            return np.zeros(2)
        return blur if length <= MAX_BLUR_PX else blur * (MAX_BLUR_PX / length)


def _bayer(img: Array) -> Array:
    """Sample a float BGR image (H, W, 3) through an RGGB Bayer mosaic and demosaic it bilinearly."""
    h, w = img.shape[:2]
    raw = np.empty((h, w), np.float32)
    raw[0::2, 0::2] = img[0::2, 0::2, 2]  # R
    raw[0::2, 1::2] = img[0::2, 1::2, 1]  # G
    raw[1::2, 0::2] = img[1::2, 0::2, 1]  # G
    raw[1::2, 1::2] = img[1::2, 1::2, 0]  # B
    raw8 = np.clip(raw + 0.5, 0, 255).astype(np.uint8)
    # OpenCV names Bayer patterns by the second row: an RGGB sensor is its ``BayerBG``
    return cv2.cvtColor(raw8, cv2.COLOR_BayerBG2BGR).astype(np.float32)


def _line_kernel(d: Array) -> Array:
    """Normalised box kernel along the displacement ``d`` (2,) (px): linear motion blur."""
    L = float(np.hypot(*d))
    size = 2 * int(math.ceil(L / 2)) + 3
    k = np.zeros((size, size), np.float32)
    c = size // 2
    n = max(2, int(math.ceil(L * 4)))
    for t in np.linspace(-0.5, 0.5, n):
        u, v = c + t * d[0], c + t * d[1]
        i, j = int(math.floor(u)), int(math.floor(v))
        fu, fv = u - i, v - j
        for di, dj, w in ((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)), (0, 1, (1 - fu) * fv), (1, 1, fu * fv)):
            if 0 <= i + di < size and 0 <= j + dj < size:
                k[j + dj, i + di] += w
    return k / k.sum()
