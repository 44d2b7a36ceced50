"""Pictures of an episode log: the camera view per step (GIF/MP4) and a top-down plot (PNG).

``fgmc render LOG --out episode.gif`` replays the log and calls :func:`render_episode` with the
beliefs; ``fgmc demo`` passes those of its closed-loop run. For every step ``k = 0..K``
of the log:

* the frame is re-rendered (:mod:`sim.camera`) from the log's true state ``truth.states[k]``
  with a background drawn from ``seed``; for a physics-world log the geometry is the one the
  detector saw, the background is new. Frames are drawn without pixel noise and exposure
  changes (:data:`ANIMATION_RENDER`): they are for people, and a noise-free GIF of a 30-step
  episode is about 1 MB instead of 4;
* the log's observation ``z_k`` (``steps[k-1].z``, the detection for a physics-world log) is a
  white cross-hair, or "no detection";
* every hypothesis' predicted projection ``h(mu_bar)`` (Algorithm 1, line 3, from the estimator's
  belief after ``k - 1`` steps and ``u_{k-1}``; at ``k = 0`` the prior's ``h(mu_0)``) is a dot
  with the 2-sigma ellipse of its innovation covariance ``H`` (line 6), coloured by the class
  probability after step ``k``'s update (colour bar in the side panel; viridis: dark = 0,
  yellow = 1). Predictions outside the image are drawn as hollow dots on the border. The legend
  says this in plain words ("predicted position", "detection"). The most probable hypotheses
  are labelled (rows that never overlap); the side panel lists as many classes as fit, most
  probable first, and sums up the rest, so a 40-class codebook draws as well as the paper's.

The top-down plot shows, from the truth, the receiver's path with its heading and field of view
every few steps, the sender's path, the true class's waypoints, and the MAP hypothesis'
estimate of the receiver's position.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF, gate_outliers
from fg_motioncomm.formats.episode import EpisodeLog
from fg_motioncomm.formats.jsonio import atomic_output
from fg_motioncomm.geometry import Array, so3_exp
from fg_motioncomm.models import observe
from sim.camera import FrameRenderer, RenderParams, Scene
from sim.sender import TrajectoryPlane

#: Width of the side panel of each animation frame (px).
PANEL_WIDTH = 240
#: How animation frames are rendered: the physics world's scene (clutter, occluders, lighting)
#: without pixel noise or exposure jitter (small GIFs).
ANIMATION_RENDER = RenderParams(noise_sd=0.0, gain_range=(1.0, 1.0))


@dataclass(frozen=True)
class StepPrediction:
    """What each hypothesis expected to see at one step.

    Attributes
    ----------
    z_hat : ndarray, shape (M, 2)
        Predicted pixel (px).
    depth : ndarray, shape (M,)
        Predicted camera depth (m); ``<= min_depth`` = behind the camera.
    S : ndarray, shape (M, 2, 2) or None
        Innovation covariance (px^2); ``None`` for the prior (k = 0).
    classes : ndarray of int, shape (M,), optional
        The class of each predicted component (of the belief the prediction was made from,
        which need not have the components of the step's belief when the mixture is managed);
        ``None``: one component per class.
    """

    z_hat: Array
    depth: Array
    S: Array | None
    classes: Array | None = None


def predictions(log: EpisodeLog, beliefs: list[GaussianMixtureBelief]) -> list[StepPrediction]:
    """Per-hypothesis predicted projections for ``k = 0..K`` (see the module docstring)."""
    ekf = MultiHypothesisEKF(np.asarray(log.codebook.waypoints), camera=log.camera, Q=log.Q, R=log.R, backend="numpy")
    z0, d0 = observe(beliefs[0].mean, log.camera)
    out = [StepPrediction(z0, d0, None, beliefs[0].classes)]
    for k, u in enumerate(log.controls):
        pred = ekf.predict(beliefs[k], u)
        out.append(StepPrediction(pred.z_hat, pred.depth, pred.S, beliefs[k].classes))
    return out


def weight_colours(weights: Array) -> list[tuple[int, int, int]]:
    """BGR colours (0..255) of class probabilities ``weights`` (M,) on the viridis map."""
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    return [tuple(int(round(255 * c)) for c in cmap(float(w))[2::-1]) for w in weights]


def _ellipse(img: np.ndarray, centre: Array, S: Array, colour: tuple[int, int, int]) -> None:
    """Draw the 2-sigma ellipse of covariance ``S`` (2, 2) (px^2) around ``centre``."""
    vals, vecs = np.linalg.eigh(0.5 * (S + S.T))
    vals = np.maximum(vals, 1e-9)
    axes = (int(round(2.0 * math.sqrt(vals[1]))), int(round(2.0 * math.sqrt(vals[0]))))
    if max(axes) > 4000:
        return
    angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
    c = (int(round(centre[0] - 0.5)), int(round(centre[1] - 0.5)))
    cv2.ellipse(img, c, axes, angle, 0, 360, colour, 1, cv2.LINE_AA)


def _ascii(name: str) -> str:
    """A class name OpenCV's fonts can draw (they have ASCII only): other characters as ``?``."""
    return "".join(c if 32 <= ord(c) < 127 else "?" for c in name)


def _fit(text: str, font: int, scale: float, width: int) -> str:
    """``text`` shortened with ``~`` until it is at most ``width`` px wide at ``scale``."""
    while len(text) > 1 and cv2.getTextSize(text, font, scale, 1)[0][0] > width:
        text = text[:-2] + "~"
    return text


def label_rows(wanted: list[float], low: float, high: float, gap: float) -> list[float]:
    """Baselines for labels that want to sit at ``wanted`` (px), at least ``gap`` apart, within ``[low, high]``.

    The order of ``wanted`` is kept; labels are pushed down where they crowd, then the block is
    moved up if it ran past ``high``. Used so that no two hypothesis labels overlap.
    """
    order = np.argsort(wanted, kind="stable")
    rows = np.empty(len(wanted))
    y = -math.inf
    for i in order:
        y = max(float(wanted[i]), y + gap, low)
        rows[i] = y
    over = (rows.max() - high) if len(rows) else 0.0
    if over > 0:
        rows = np.maximum(rows - over, low + gap * np.argsort(np.argsort(rows)))
    return rows.tolist()


def annotate_frame(
    image: np.ndarray,
    k: int,
    log: EpisodeLog,
    pred: StepPrediction,
    belief: GaussianMixtureBelief,
) -> np.ndarray:
    """The camera image with the observation and the hypotheses, plus the side panel.

    The :data:`IMAGE_LABELS` most probable hypotheses in view are labelled, their labels set in
    rows that do not overlap; the side panel lists the classes by probability, as many as fit
    (the true class always among them), and sums up the others.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3), uint8
        BGR camera frame of step ``k``.
    k : int
        Step (0 = after initialisation).
    log : EpisodeLog
    pred : StepPrediction
        Predictions of step ``k``.
    belief : GaussianMixtureBelief
        Belief after step ``k`` (its weights colour the hypotheses).

    Returns
    -------
    ndarray, shape (H, W + PANEL_WIDTH, 3), uint8
    """
    cam = log.camera
    h, w = image.shape[:2]
    img = image.copy()
    names = log.codebook.class_names
    colours = weight_colours(belief.weights)  # per class
    cls = belief.classes if pred.classes is None else pred.classes  # predicted component -> class
    weights = belief.weights[cls]  # each component drawn with its class's probability
    font = cv2.FONT_HERSHEY_SIMPLEX
    drawn: list[tuple[int, tuple[int, int]]] = []
    for m in np.argsort(weights, kind="stable"):  # most probable drawn last, on top
        z, colour = pred.z_hat[m], colours[cls[m]]
        if not pred.depth[m] > cam.min_depth or not np.all(np.isfinite(z)):
            continue
        inside = bool(cam.inside(z, pred.depth[m]))
        zc = np.clip(z, [4.0, 4.0], [w - 5.0, h - 5.0])
        c = (int(round(zc[0] - 0.5)), int(round(zc[1] - 0.5)))
        if pred.S is not None and inside:
            _ellipse(img, z, pred.S[m], colour)
        cv2.circle(img, c, 4, colour, -1 if inside else 2, cv2.LINE_AA)
        cv2.circle(img, c, 5, (0, 0, 0), 1, cv2.LINE_AA)
        drawn.append((int(m), c))
    # labels of the most probable components (one per class), in one column beside the dots and the
    # detection (the drone is drawn around it), in rows that never overlap
    labelled, named = [], set()
    for mc in sorted(drawn, key=lambda mc: -weights[mc[0]]):
        if int(cls[mc[0]]) not in named and len(labelled) < IMAGE_LABELS:
            named.add(int(cls[mc[0]]))
            labelled.append(mc)
    z_obs = None if k == 0 else log.observations[k - 1]
    texts = [_fit(_ascii(names[cls[m]]), font, 0.45, 110) for m, _ in labelled]
    widest = max((cv2.getTextSize(t, font, 0.45, 1)[0][0] for t in texts), default=0)
    keep_clear = [(c[0] - 6.0, c[0] + 6.0) for _, c in drawn]
    if z_obs is not None:
        keep_clear.append((z_obs[0] - DRONE_CLEARANCE, z_obs[0] + DRONE_CLEARANCE))
    x = label_column(keep_clear, widest + 14, w)
    rows = label_rows([c[1] + 4.0 for _, c in labelled], 14.0, h - 6.0, LABEL_GAP)
    for (m, c), y, text in zip(labelled, rows, texts, strict=True):
        anchor = (x, int(round(y)))
        cv2.line(img, c, (anchor[0] - 3, anchor[1] - 4), (0, 0, 0), 3, cv2.LINE_AA)
        cv2.line(img, c, (anchor[0] - 3, anchor[1] - 4), colours[cls[m]], 1, cv2.LINE_AA)
        cv2.rectangle(img, (anchor[0] - 2, anchor[1] - 10), (anchor[0] + 8, anchor[1]), (0, 0, 0), -1)
        cv2.rectangle(img, (anchor[0] - 1, anchor[1] - 9), (anchor[0] + 7, anchor[1] - 1), colours[cls[m]], -1)
        cv2.putText(img, text, (anchor[0] + 12, anchor[1]), font, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, text, (anchor[0] + 12, anchor[1]), font, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    clutter = False
    if z_obs is not None:
        c = (int(round(z_obs[0] - 0.5)), int(round(z_obs[1] - 0.5)))
        clutter = taken_for_clutter(np.asarray(z_obs, dtype=float), pred, cam)
        for col, th in (((0, 0, 0), 3), (CLUTTER_COLOUR if clutter else (255, 255, 255), 1)):
            cv2.line(img, (c[0] - 14, c[1]), (c[0] - 5, c[1]), col, th, cv2.LINE_AA)
            cv2.line(img, (c[0] + 5, c[1]), (c[0] + 14, c[1]), col, th, cv2.LINE_AA)
            cv2.line(img, (c[0], c[1] - 14), (c[0], c[1] - 5), col, th, cv2.LINE_AA)
            cv2.line(img, (c[0], c[1] + 5), (c[0], c[1] + 14), col, th, cv2.LINE_AA)
    return np.concatenate([img, side_panel(h, k, log, belief, colours, clutter)], axis=1)


def label_column(keep_clear: list[tuple[float, float]], width: float, image_width: int) -> int:
    """The left edge (px) of a label column ``width`` px wide that misses every span in ``keep_clear``.

    Right of everything to keep clear if it fits in the image, else left of it, else the side
    with more room (the labels' leader lines reach their dots either way).
    """
    if not keep_clear:
        return 8
    lo = min(a for a, _ in keep_clear)
    hi = max(b for _, b in keep_clear)
    right, left = hi + 12.0, lo - 12.0 - width
    if right + width <= image_width - 4:
        return int(round(right))
    if left >= 4:
        return int(round(left))
    return int(round(min(right, image_width - 4 - width))) if image_width - hi > lo else 4


def taken_for_clutter(z: Array, pred: StepPrediction, cam) -> bool:
    """Whether no hypothesis takes the detection ``z`` (2,) (px): the estimators' rule.

    A hypothesis takes it when its sender is in front of the camera, it can explain a detection
    in the image (``Camera.can_explain``) and ``log N(z; z_hat, S) >= `` the clutter density
    (the outlier gate, eq. 15 against ``Camera.clutter_log_density``). ``False`` without the
    prediction's ``S`` (the prior).
    """
    if pred.S is None:
        return False
    ok = cam.can_explain(pred.z_hat, pred.depth)
    S, r = pred.S[ok], z - pred.z_hat[ok]
    maha = np.einsum("mi,mi->m", r, np.linalg.solve(S, r[..., None])[..., 0])
    loglik = -0.5 * (maha + np.log(np.linalg.det(S))) - math.log(2.0 * math.pi)
    return not bool(np.any(gate_outliers(loglik, cam.clutter_log_density())))


#: Hypotheses labelled in the camera image (the most probable ones in view); the panel lists the rest.
IMAGE_LABELS = 5
#: Least vertical distance between two labels' baselines (px).
LABEL_GAP = 16
#: Height of one class row of the side panel (px).
PANEL_ROW = 22
#: Height the panel keeps below the class rows (entropy, true class, legend, colour bar) (px).
PANEL_FOOTER = 210
#: Horizontal half-width (px) kept free of labels around the detection, where the drone is drawn.
DRONE_CLEARANCE = 40.0
#: Colour (BGR) of the cross of a detection that no hypothesis takes (taken for clutter).
CLUTTER_COLOUR = (60, 60, 230)
#: The panel's legend of the drawing, in plain words.
LEGEND = (
    "dot: predicted position of", "the sender, one per hypothesis", "ring: its 2-sigma spread", "cross: the detection",
    "red cross: taken for clutter",
)  # fmt: skip


def panel_classes(weights: Array, true_index: int | None, rows: int) -> tuple[list[int], int]:
    """The classes the side panel lists, and how many it leaves out.

    All of them in the codebook's order when they fit in ``rows``; otherwise the most probable
    ``rows - 1`` (the true class among them) and one row for the summary line of the others.
    """
    order = [int(m) for m in np.argsort(-np.asarray(weights), kind="stable")]
    if len(order) <= rows:
        return list(range(len(order))), 0  # all of them, in the codebook's order (rows do not jump)
    keep = order[: max(rows - 1, 1)]
    if true_index is not None and true_index not in keep:
        keep[-1] = true_index
    return keep, len(order) - len(keep)


def side_panel(
    h: int,
    k: int,
    log: EpisodeLog,
    belief: GaussianMixtureBelief,
    colours: list[tuple[int, int, int]],
    clutter: bool = False,
) -> np.ndarray:
    """The side panel of a frame (``PANEL_WIDTH`` x ``h``): step, control, detection, class probabilities, legend.

    ``clutter``: the step's detection was taken for clutter by every hypothesis (said after it).
    """
    names = log.codebook.class_names
    weights = belief.weights
    font = cv2.FONT_HERSHEY_SIMPLEX
    panel = np.full((h, PANEL_WIDTH, 3), 32, np.uint8)
    white, grey = (240, 240, 240), (170, 170, 170)
    y = 26

    def text(s: str, colour: tuple[int, int, int] = white, scale: float = 0.5) -> None:
        nonlocal y
        cv2.putText(panel, s, (12, y), font, scale, colour, 1, cv2.LINE_AA)
        y += int(24 * scale / 0.5)

    text(f"step {k} / {log.K}", scale=0.6)
    z_obs = None if k == 0 else log.observations[k - 1]
    if k == 0:
        text("prior (after the stationary", grey)
        text("execution)", grey)
    else:
        u = log.controls[k - 1]
        text(f"u: lateral {u[4]:+.1f} m, yaw {math.degrees(u[2]):+.0f} deg", grey, 0.42)
        seen = "no detection" if z_obs is None else f"({z_obs[0]:.1f}, {z_obs[1]:.1f}) px"
        text("z: " + seen + (", clutter" if clutter else ""), grey, 0.42)
    y += 8
    text("P(class):" if k == 0 else "P(class) after the update:")
    true_index = log.codebook.index(log.truth_class) if log.truth_class else None
    rows = max(1, (h - y - PANEL_FOOTER) // PANEL_ROW)
    shown, hidden = panel_classes(weights, true_index, rows)
    x0, x1 = 100, PANEL_WIDTH - 50
    for m in shown:
        label = _fit(_ascii(names[m]) + (" *" if m == true_index else ""), font, 0.45, x0 - 16)
        cv2.putText(panel, label, (12, y + 12), font, 0.45, white, 1, cv2.LINE_AA)
        cv2.rectangle(panel, (x0, y), (x1, y + 14), (70, 70, 70), -1)
        cv2.rectangle(panel, (x0, y), (x0 + int(round((x1 - x0) * weights[m])), y + 14), colours[m], -1)
        cv2.putText(panel, f"{weights[m]:.2f}", (x1 + 4, y + 12), font, 0.42, white, 1, cv2.LINE_AA)
        y += PANEL_ROW
    if hidden:
        rest = float(np.sum(weights)) - float(np.sum(weights[shown]))
        cv2.putText(panel, f"+ {hidden} more classes, P = {rest:.2f}", (12, y + 12), font, 0.42, grey, 1, cv2.LINE_AA)
        y += PANEL_ROW
    y += 12
    text(f"entropy {belief.entropy:.3f} nats", grey, 0.45)
    if log.truth_class:
        text(_fit(f"* true class: {_ascii(log.truth_class)}", font, 0.45, PANEL_WIDTH - 16), grey, 0.45)
    y += 10
    for line in LEGEND:
        text(line, grey, 0.42)
    bar_y = y + 4
    bar = np.array(weight_colours(np.linspace(0.0, 1.0, PANEL_WIDTH - 24)), np.uint8)
    panel[bar_y : bar_y + 12, 12 : PANEL_WIDTH - 12] = bar[None, :, :]
    cv2.putText(panel, "P = 0", (12, bar_y + 28), font, 0.4, grey, 1, cv2.LINE_AA)
    cv2.putText(panel, "1", (PANEL_WIDTH - 22, bar_y + 28), font, 0.4, grey, 1, cv2.LINE_AA)
    return panel


def write_animation(frames: list[np.ndarray], path: str | os.PathLike[str], fps: float) -> Path:
    """Write BGR frames as an animated GIF (Pillow) or an MP4 (OpenCV, ``mp4v``), by suffix."""
    out = Path(path)
    suffix = out.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise InputError(f"out: expected a .gif or .mp4 file name, got {str(out)!r}")
    with atomic_output(out) as tmp:
        if suffix == ".gif":
            from PIL import Image

            images = [
                Image.fromarray(cv2.cvtColor(f, cv2.COLOR_BGR2RGB)).quantize(colors=255, method=2) for f in frames
            ]
            images[0].save(
                tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0,
                optimize=True,
            )  # fmt: skip
        else:
            h, w = frames[0].shape[:2]
            writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
            if not writer.isOpened():
                raise InputError(f"out: OpenCV cannot write MP4 here ({out}); use a .gif")
            for f in frames:
                writer.write(f)
            writer.release()
    return out


def plot_topdown(log: EpisodeLog, beliefs: list[GaussianMixtureBelief], path: str | os.PathLike[str]) -> Path:
    """Top-down plot of both robots' true paths and the MAP receiver estimate, and the sender in its plane (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.patches import Polygon

    from fg_motioncomm.reporting.plots import drawable, save_figure

    S = np.asarray(log.truth_states)
    m_true = log.codebook.index(log.truth_class)
    w = np.asarray(log.codebook.waypoints)[m_true]
    fig = Figure(figsize=(12.0, 6.0), dpi=110, layout="constrained")
    ax, ax2 = fig.subplots(1, 2, width_ratios=[1.6, 1.0])
    hfov = math.radians(log.camera.fov_deg[0]) / 2
    every = max(1, log.K // 6)
    for k in range(0, log.K + 1, every):
        R = so3_exp(S[k, 0:3])
        axis = R @ log.camera.R_cb[:, 2]
        yaw = math.atan2(axis[1], axis[0])
        p = S[k, 3:5]
        reach = float(np.linalg.norm(S[k, 6:8] - p)) + 0.6  # the wedge reaches past the sender
        wedge = [p, p + reach * np.array([math.cos(yaw + hfov), math.sin(yaw + hfov)]),
                 p + reach * np.array([math.cos(yaw - hfov), math.sin(yaw - hfov)])]  # fmt: skip
        ax.add_patch(Polygon(wedge, closed=True, facecolor="C0", alpha=0.04, edgecolor="C0", lw=0.5))
        ax.annotate("", xy=p + 0.4 * np.array([math.cos(yaw), math.sin(yaw)]), xytext=p,
                    arrowprops={"arrowstyle": "-|>", "color": "C0", "lw": 1.2})  # fmt: skip
        ax.annotate(f"{k}", p, xytext=(-12, -12), textcoords="offset points", fontsize=7, color="C0")
    ax.plot(S[:, 3], S[:, 4], "-o", color="C0", ms=3, lw=1.5, label="receiver (truth)")
    est = np.array([b.mean[b.map_component, 3:5] for b in beliefs])
    ax.plot(est[:, 0], est[:, 1], "--", color="C0", alpha=0.6, lw=1.0, label="receiver (MAP estimate)")
    ax.plot(S[:, 6], S[:, 7], "-", color="C1", lw=1.0, alpha=0.8, label="sender (truth)")
    ax.plot(S[:, 6], S[:, 7], "o", color="C1", ms=3)
    ax.plot(w[:, 0], w[:, 1], "kx", ms=7, label=drawable(f"waypoints of {log.truth_class!r}"))
    ax.plot(*S[0, 3:5], marker="s", color="C0", ms=8, ls="none", label="receiver start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.08)
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("x (m), trajectory frame")
    ax.set_ylabel("y (m)")
    final = beliefs[-1]
    ax.set_title(
        drawable(
            f"top-down: {log.K} steps, true class {log.truth_class}, final MAP "
            f"{log.codebook.class_names[final.map_index]} (P = {final.weights[final.map_index]:.2f})"
        ),
        fontsize=10,
    )
    ax.legend(loc="best", fontsize=8)
    # the sender in its own (vertical) plane: where it actually was at each step vs. the waypoints
    try:
        plane = TrajectoryPlane.from_points(w, tol=math.inf)
    except ValueError:  # pragma: no cover - tol=inf accepts any points
        plane = None
    if plane is not None:
        ab = plane.to_plane(S[:, 6:9])
        wab = plane.to_plane(w)
        ax2.plot(wab[:, 0], wab[:, 1], "k--", lw=0.8, alpha=0.6)
        ax2.plot(wab[:, 0], wab[:, 1], "kx", ms=8, label=drawable(f"waypoints of {log.truth_class!r}"))
        for j, q in enumerate(wab):
            ax2.annotate(f"{j}", q, xytext=(6, 4), textcoords="offset points", fontsize=8)
        ax2.plot(ab[:, 0], ab[:, 1], "o", color="C1", ms=4, alpha=0.7, label="sender at the step times (truth)")
        dev = np.array([np.min(np.linalg.norm(wab - q, axis=1)) for q in ab])
        ax2.set_title(f"sender in its plane: largest miss {100 * dev.max():.1f} cm", fontsize=10)
        ax2.set_aspect("equal", adjustable="datalim")
        ax2.margins(0.15)
        ax2.grid(True, alpha=0.3)
        ax2.set_xlabel("horizontal in-plane axis (m)")
        ax2.set_ylabel("z (m)")
        ax2.legend(loc="center", fontsize=8)
    return save_figure(fig, path, option="plot")  # the render_episode parameter it comes from


def check_render_outputs(
    log: EpisodeLog, out: str | os.PathLike[str], plot: str | os.PathLike[str] | None, fps: float
) -> tuple[Path, Path]:
    """Check what :func:`render_episode` needs before any work; returns the animation and plot paths.

    Raises
    ------
    InputError
        The log has no true states, ``out`` is not ``.gif``/``.mp4``, ``plot`` is not ``.png``, or
        ``fps`` is not a positive number.
    """
    if log.truth_states is None or log.truth_class is None:
        raise InputError("truth.states: the log has no true states to render the camera view and the paths from")
    if not fps > 0 or not math.isfinite(fps):
        raise InputError(f"fps: must be a positive number, got {fps}")
    out = Path(out)
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise InputError(f"out: expected a .gif or .mp4 file name, got {str(out)!r}")
    plot = out.with_name(out.stem + "_topdown.png") if plot is None else Path(plot)
    if plot.suffix.lower() != ".png":
        raise InputError(f"plot: expected a .png file name, got {str(plot)!r}")
    return out, plot


def render_episode(
    log: EpisodeLog,
    beliefs: list[GaussianMixtureBelief],
    out: str | os.PathLike[str],
    plot: str | os.PathLike[str] | None = None,
    seed: int = 0,
    fps: float = 2.0,
) -> tuple[Path, Path]:
    """Write the animation and the top-down plot of ``log`` with an estimator's ``beliefs``.

    Parameters
    ----------
    log : EpisodeLog
        Needs ``truth`` with ``states`` (the frames are rendered from them).
    beliefs : list of GaussianMixtureBelief
        The estimator's beliefs after 0, 1, ..., K steps of ``log`` (a replay's
        :attr:`~fg_motioncomm.running.replay.ReplayResult.beliefs`, or those of the closed-loop run
        that recorded the log).
    out : path
        ``.gif`` or ``.mp4``.
    plot : path, optional
        PNG of the top-down plot; ``<out stem>_topdown.png`` next to ``out`` by default.
    seed : int
        Seed of the re-rendered background.
    fps : float
        Frames (steps) per second of the animation.

    Returns
    -------
    (animation path, plot path)

    Raises
    ------
    InputError
        The log has no true states, ``beliefs`` does not have ``K + 1`` entries, or a bad output
        name or frame rate.
    """
    out, plot = check_render_outputs(log, out, plot, fps)
    if len(beliefs) != log.K + 1:
        raise InputError(f"beliefs: expected {log.K + 1} beliefs (steps 0..{log.K} of the log), got {len(beliefs)}")
    preds = predictions(log, beliefs)
    rng = np.random.default_rng(seed)
    centroid = np.asarray(log.codebook.waypoints).reshape(-1, 3).mean(axis=0)
    renderer = FrameRenderer(log.camera, Scene.generate(rng, ANIMATION_RENDER, centroid), ANIMATION_RENDER)
    frames = []
    for k in range(log.K + 1):
        frame = renderer.render(log.truth_states[k], rng)
        frames.append(annotate_frame(frame.image, k, log, preds[k], beliefs[k]))
    return write_animation(frames, out, fps), plot_topdown(log, beliefs, plot)
