"""Rendered camera frames (Sec. II-C, VI-A): what the receiver's forward camera sees.

A frame is rendered from the receiver's **true** camera pose with the scenario's intrinsics
(640 x 480, 80.1 x 64.5 deg field of view, ``fg_motioncomm.models.paper_camera``):

1. **Background**: a panorama drawn once per episode from the episode's generator and fixed in
   the trajectory frame (so it moves in the image when the receiver turns): a sky with clouds
   above the horizon, a dark tree line on it, a textured ground below. Every colour is of low
   chroma (``R - max(G, B) < 30`` of 255), none is orange. Each pixel's ray is looked up in the
   panorama by azimuth and elevation (``cv2.remap``).
2. **Sender**: a sphere of radius :data:`SENDER_RADIUS` (0.15 m, the size of a Hummingbird's
   frame with its battery), painted a saturated orange, drawn as a disc of radius
   ``r_px = f_x * radius / depth`` centred on the projection ``h(s)`` of its centre (eqs. 6-9),
   anti-aliased by exact-enough pixel coverage ``clip(r_px - d + 0.5, 0, 1)``, lit from above
   (the lower rim 25 % darker), clipped at the image border. A sphere's image is an ellipse
   slightly off ``h(s)`` when seen off-axis; at the scenario's distances the difference is
   ``(radius / depth)^2`` relative, below 0.1 px, and is ignored.
3. **Camera**: a global gain ``U(0.9, 1.1)`` (auto-exposure), a Gaussian blur of
   ``blur_sigma`` px (optics), Gaussian pixel noise of ``noise_sd`` grey levels, 8-bit BGR.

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

#: Physical radius of the sender's visible body (m).
SENDER_RADIUS = 0.15
#: Sender colour (BGR, 0..255): saturated orange, chroma R - max(G, B) = 140.
SENDER_BGR = (30.0, 100.0, 240.0)


@dataclass(frozen=True)
class RenderParams:
    """How frames are rendered.

    Parameters
    ----------
    sender_radius : float
        Radius of the sender's body (m).
    sender_bgr : tuple of float
        Its colour (BGR, 0..255).
    shading : float
        Fraction by which the lower rim is darker than the top (light from above).
    gain_range : tuple of float
        Range of the per-frame global gain (uniform).
    blur_sigma : float
        Optical blur (px); 0 disables it.
    noise_sd : float
        Pixel noise per channel (grey levels of 255).
    panorama_size : tuple of int
        Background panorama ``(height, width)`` (px) covering 180 x 360 deg.
    """

    sender_radius: float = SENDER_RADIUS
    sender_bgr: tuple[float, float, float] = SENDER_BGR
    shading: float = 0.25
    gain_range: tuple[float, float] = (0.9, 1.1)
    blur_sigma: float = 0.7
    noise_sd: float = 4.0
    panorama_size: tuple[int, int] = (1024, 2048)

    def __post_init__(self) -> None:
        if not self.sender_radius > 0.0:
            raise ValueError(f"RenderParams.sender_radius: must be positive, got {self.sender_radius!r}")
        if self.noise_sd < 0.0 or self.blur_sigma < 0.0:
            raise ValueError("RenderParams: noise_sd and blur_sigma must be >= 0")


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


@dataclass(frozen=True, eq=False)
class Background:
    """A panorama fixed in the trajectory frame, looked up by a ray's azimuth and elevation.

    Attributes
    ----------
    panorama : ndarray, shape (H, W, 3), float32
        BGR (0..255); column = azimuth from -pi (left edge) to pi, row = elevation from
        +pi/2 (top) to -pi/2.
    """

    panorama: Array

    @classmethod
    def generate(cls, rng: np.random.Generator, size: tuple[int, int] = (1024, 2048)) -> Background:
        """Draw a new panorama (sky, clouds, tree line, textured ground) from ``rng``."""
        h, w = size
        el = (0.5 - (np.arange(h, dtype=np.float32) + 0.5) / h) * np.float32(math.pi)  # (h,)
        az = ((np.arange(w, dtype=np.float32) + 0.5) / w - 0.5) * np.float32(2 * math.pi)  # (w,)
        up = np.clip(el / (math.pi / 2), 0.0, 1.0)[:, None, None] ** 0.5
        horizon_sky = np.array([215.0, 205.0, 195.0], dtype=np.float32)
        zenith = np.array([205.0, 160.0, 120.0], dtype=np.float32)
        sky = horizon_sky * (1 - up) + zenith * up
        clouds = np.clip((_fractal(rng, (h, w), 6, 5) - 0.15) * 2.5, 0.0, 1.0)[:, :, None]
        sky = sky * (1 - 0.6 * clouds) + np.float32(235.0) * 0.6 * clouds
        tex = _fractal(rng, (h, w), 16, 7)[:, :, None]
        soil = _fractal(rng, (h, w), 4, 3)[:, :, None]
        ground = np.array([80.0, 100.0, 95.0], dtype=np.float32) + 28.0 * tex
        ground = ground + soil * np.array([-10.0, -5.0, 6.0], dtype=np.float32)
        profile = np.radians(1.5 + 3.0 * np.clip(_fractal(rng, (2, w), 24, 4)[0] + 0.5, 0.0, 1.5))  # (w,)
        trees = (el[:, None] >= 0) & (el[:, None] < profile[None, :])
        tree_col = np.array([50.0, 72.0, 58.0], dtype=np.float32) + 12.0 * tex
        pano = np.where((el >= 0)[:, None, None], sky, ground)
        pano = np.where(trees[:, :, None], tree_col, pano)
        del az
        return cls(np.clip(pano, 0.0, 255.0).astype(np.float32))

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
        Drawn disc radius (px); 0 when behind.
    visibility : str
        ``"full"`` (the whole disc inside the image), ``"clipped"`` (centre inside, disc cut by
        the border), ``"out"`` (centre outside the image, a part of the disc may show) or
        ``"behind"``.
    """

    image: np.ndarray
    z_true: Array
    depth: float
    radius_px: float
    visibility: str

    @property
    def observable(self) -> bool:
        """Whether the model would observe the sender (``Camera.inside`` of the true projection)."""
        return self.visibility in ("full", "clipped")


def classify(z: ArrayLike, depth: float, radius_px: float, camera: Camera) -> str:
    """Visibility class of a disc of ``radius_px`` at pixel ``z`` (2,) and ``depth`` (m), see :class:`Frame`."""
    z = np.asarray(z, dtype=float)
    if not depth > camera.min_depth or not np.all(np.isfinite(z)):
        return "behind"
    if not bool(camera.inside(z, depth)):
        return "out"
    r = radius_px
    if z[0] - r >= 0.0 and z[0] + r <= camera.width and z[1] - r >= 0.0 and z[1] + r <= camera.height:
        return "full"
    return "clipped"


def draw_sender(img: Array, z: ArrayLike, radius_px: float, params: RenderParams) -> None:
    """Blend the sender's disc into ``img`` (H, W, 3) float32 in place, clipped to the image."""
    h, w = img.shape[:2]
    cu, cv_ = float(z[0]), float(z[1])
    r = float(radius_px)
    i0, i1 = max(int(math.floor(cu - r - 1)), 0), min(int(math.ceil(cu + r + 1)), w)
    j0, j1 = max(int(math.floor(cv_ - r - 1)), 0), min(int(math.ceil(cv_ + r + 1)), h)
    if i0 >= i1 or j0 >= j1:
        return
    yy, xx = np.mgrid[j0:j1, i0:i1].astype(np.float32) + np.float32(0.5)
    dist = np.hypot(xx - cu, yy - cv_)
    alpha = np.clip(r - dist + 0.5, 0.0, 1.0)[:, :, None]
    light = 1.0 - params.shading * 0.5 * (1.0 + np.clip((yy - cv_) / max(r, 1e-6), -1.0, 1.0))
    colour = np.asarray(params.sender_bgr, dtype=np.float32) * light[:, :, None]
    patch = img[j0:j1, i0:i1]
    img[j0:j1, i0:i1] = alpha * colour + (1.0 - alpha) * patch


@dataclass(eq=False)
class FrameRenderer:
    """Renders frames of one camera over one background.

    Parameters
    ----------
    camera : Camera
    background : Background
    params : RenderParams
    """

    camera: Camera
    background: Background
    params: RenderParams = field(default_factory=RenderParams)
    _rays: Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rays = pixel_rays(self.camera)

    def render(self, s: ArrayLike, rng: np.random.Generator) -> Frame:
        """Render the frame of joint state ``s = (omega, t, x)`` (9,) (rad, m, m).

        Parameters
        ----------
        s : array-like, shape (9,)
            True receiver pose and sender position.
        rng : numpy.random.Generator
            The frame's gain and pixel noise.
        """
        s = np.asarray(s, dtype=float)
        cam, p = self.camera, self.params
        R_wc = so3_exp(s[0:3]) @ cam.R_cb
        img = self.background.view(R_wc, self._rays, (cam.height, cam.width))
        z, depth = observe(s, cam)
        depth = float(depth)
        radius = cam.K[0, 0] * p.sender_radius / depth if depth > cam.min_depth else 0.0
        if radius > 0.0 and np.all(np.isfinite(z)):
            draw_sender(img, z, radius, p)
        img *= np.float32(rng.uniform(*p.gain_range))
        if p.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), p.blur_sigma)
        if p.noise_sd > 0:
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(p.noise_sd)
        image = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        return Frame(image, np.asarray(z, dtype=float), depth, float(radius), classify(z, depth, radius, cam))
