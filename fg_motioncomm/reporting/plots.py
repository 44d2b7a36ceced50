"""Figures from codebooks and saved results (PNG, matplotlib's Agg backend, imported lazily).

Nothing here computes an estimate: plots read codebooks and saved files only, so that the
CLI starts fast and a figure can be redrawn later from the same file.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.formats.codebook import Codebook
from fg_motioncomm.formats.jsonio import atomic_output
from fg_motioncomm.geometry import Array

#: Waypoints whose x spread is below this (m) are drawn in the (y, z) plane directly.
PLANAR_TOL = 1e-9


def save_figure(fig, path: str | os.PathLike[str], dpi: float | None = None, option: str = "path") -> Path:
    """Write a matplotlib figure to a PNG atomically (temporary file, then rename); returns the path.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : path
        Target file; its folder is created. A folder as target is an ``InputError`` naming
        ``option``, and nothing is left behind on failure.
    dpi : float, optional
        Resolution; the figure's own by default.
    """
    with atomic_output(path, option) as tmp:
        fig.savefig(tmp, dpi=dpi if dpi is not None else "figure", format="png")
    return Path(path)


def plane_axes(points: Array) -> tuple[Array, Array, str, str]:
    """Two in-plane axes to draw 3-D waypoints on, and their labels.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Waypoints (m).

    Returns
    -------
    e_right, e_up : ndarray, shape (3,)
        Orthonormal axes: the trajectory frame's y and z when all points share one x (the
        paper's vertical plane x = const, seen from -x with y to the right and z up); otherwise the
        best-fit plane's axes closest to y and z.
    label_right, label_up : str
        Axis labels.
    """
    p = np.asarray(points, dtype=float)
    if np.ptp(p[:, 0]) <= PLANAR_TOL:
        return np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0]), "y (m)", "z (m)"
    _, _, vt = np.linalg.svd(p - p.mean(axis=0))
    normal = vt[2]
    up = np.array([0.0, 0.0, 1.0]) - normal[2] * normal  # world z projected onto the plane
    if np.linalg.norm(up) < 1e-6:  # a horizontal plane: its "up" is world x
        up = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
    up /= np.linalg.norm(up)
    right = np.cross(up, normal)
    if right[1] < 0:  # keep "right" along +y so the picture reads like the planar case
        right = -right
    return right, up, "in-plane axis ~ y (m)", "in-plane axis ~ z (m)"


def plot_codebook(codebook: Codebook, path: str | os.PathLike[str]) -> Path:
    """Draw every class's waypoints in the codebook's plane and save a PNG.

    Each class is a polyline through its numbered waypoints with arrows along the direction of
    travel, and a dashed closing segment ``w_n -> w_0`` (a repeated execution goes from ``w_n``
    back to ``w_1`` through ``w_0``). The shared first waypoint is marked with a star. Axes are
    equal, y to the right and z up (see :func:`plane_axes`).

    Parameters
    ----------
    codebook : Codebook
        The codebook to draw.
    path : str or path-like
        PNG file to write (parent directories created).

    Returns
    -------
    Path
        The file written.
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    W = codebook.waypoints
    right, up, xlabel, ylabel = plane_axes(W.reshape(-1, 3))
    uv = np.stack([W @ right, W @ up], axis=-1)  # (M, n + 1, 2)
    span = float(np.max(np.ptp(uv.reshape(-1, 2), axis=0)))

    fig = Figure(figsize=(7.6, 6.0), dpi=120, layout="constrained")
    ax = fig.add_subplot()
    colors = [f"C{m}" for m in range(codebook.M)]
    for m, name in enumerate(codebook.class_names):
        pts, c = uv[m], colors[m]
        ax.plot(pts[:, 0], pts[:, 1], "-o", color=c, lw=1.8, ms=5, label=wrapped(drawable(name), 24))
        ax.plot(pts[[-1, 0], 0], pts[[-1, 0], 1], "--", color=c, lw=1.0, alpha=0.6)
        for j in range(len(pts) - 1):
            a, b = pts[j], pts[j + 1]
            ax.annotate(
                "",
                xy=a + 0.62 * (b - a),
                xytext=a + 0.38 * (b - a),
                arrowprops={"arrowstyle": "-|>", "color": c, "lw": 1.8, "mutation_scale": 16},
            )
        centre = pts.mean(axis=0)
        for j, p in enumerate(pts[1:], start=1):  # numbers just outside the shape, away from its centre
            d = p - centre
            d = d / max(float(np.linalg.norm(d)), 1e-12)
            xy = p + 0.045 * span * (1 + 0.5 * m) * d
            ax.annotate(f"{j}", xy, color=c, fontsize=9, fontweight="bold", ha="center", va="center")
    w0 = uv[0, 0]
    ax.plot(*w0, marker="*", ms=18, color="k", ls="none", label="shared first waypoint", zorder=5)
    ax.annotate("0", w0 + np.array([0.0, 0.05 * span]), fontsize=9, fontweight="bold", ha="center", va="center")
    ax.set_aspect("equal", adjustable="datalim")
    ax.margins(0.12)
    ax.grid(True, alpha=0.3)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(wrapped(drawable(f"codebook {codebook.name!r}: {codebook.M} classes, n = {codebook.n}"), 56))
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=9)
    return save_figure(fig, path)


#: A probability plot names at most this many classes in its legend (the true class and the most
#: probable at the end); the others are drawn thin and grey under one legend entry.
LEGEND_CLASSES = 8


def wrapped(text: str, width: int) -> str:
    """``text`` broken into lines of at most ``width`` characters (a long name would be clipped)."""
    import textwrap

    return "\n".join(textwrap.wrap(text, width, break_long_words=True)) or text


def drawable(text: str) -> str:
    """``text`` with the characters matplotlib's default font cannot draw written as ``\\uXXXX``.

    A codebook may name its classes in any script; a character missing from the font would draw
    as a box and make matplotlib warn, so it is spelled out instead.
    """
    missing = [c for c in text if ord(c) > 126 and ord(c) not in _font_charmap()]
    if not missing:
        return text
    return "".join(c.encode("ascii", "backslashreplace").decode() if c in missing else c for c in text)


def _font_charmap() -> frozenset[int]:
    """Code points of matplotlib's default sans-serif font (cached)."""
    global _CHARMAP
    if _CHARMAP is None:
        from matplotlib import font_manager, ft2font

        path = font_manager.findfont(font_manager.FontProperties(family=["sans-serif"]))
        _CHARMAP = frozenset(ft2font.FT2Font(path).get_charmap())
    return _CHARMAP


_CHARMAP: frozenset[int] | None = None


def legend_classes(final_weights: Array, true_index: int | None, limit: int = LEGEND_CLASSES) -> list[int]:
    """The classes a legend names: all when at most ``limit``, else the true class and the most probable at the end."""
    M = len(final_weights)
    if M <= limit:
        return list(range(M))
    order = [int(m) for m in np.argsort(-np.asarray(final_weights), kind="stable")]
    keep = [true_index] if true_index is not None else []
    keep += [m for m in order if m != true_index][: limit - len(keep)]
    return sorted(keep)


def plot_probabilities(
    beliefs: list[GaussianMixtureBelief],
    class_names: tuple[str, ...],
    true_class: str | None,
    path: str | os.PathLike[str],
    title: str = "",
) -> Path:
    """Class probabilities and entropy against the step (the belief after k steps).

    With more than :data:`LEGEND_CLASSES` classes only the true class and the most probable ones
    at the end are named; the others are thin grey lines ("other classes").

    Parameters
    ----------
    beliefs : list of GaussianMixtureBelief
        Beliefs after 0, 1, ..., K steps.
    class_names : tuple of str
    true_class : str or None
        Drawn thicker and marked in the legend.
    path : path
        PNG to write (atomically).
    title : str
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    from fg_motioncomm.metrics import DECISION_THRESHOLD

    W = np.array([b.weights for b in beliefs])
    H = np.array([b.entropy for b in beliefs])
    k = np.arange(len(beliefs))
    true_index = class_names.index(true_class) if true_class in class_names else None
    named = legend_classes(W[-1], true_index)
    fig = Figure(figsize=(7.5, 5.5), dpi=110, layout="constrained")
    ax1, ax2 = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    others = [i for i in range(len(class_names)) if i not in named]
    for n, i in enumerate(others):
        ax1.plot(k, W[:, i], lw=0.8, color="0.7", label=f"other classes ({len(others)})" if n == 0 else None)
    for c, i in enumerate(named):
        is_true = i == true_index
        name = drawable(class_names[i])
        ax1.plot(
            k, W[:, i], lw=2.6 if is_true else 1.4, color=f"C{c % 10}", label=f"{name} (true)" if is_true else name
        )
    ax1.axhline(DECISION_THRESHOLD, color="0.6", ls=":", lw=1, label=f"decision threshold {DECISION_THRESHOLD:g}")
    ax1.set_ylim(-0.02, 1.02)
    ax1.set_ylabel("P(class)")
    ax1.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False, fontsize=9)
    ax1.grid(alpha=0.3)
    ax1.set_title(drawable(title), fontsize=10)
    ax2.plot(k, H, color="k")
    ax2.set_ylabel("entropy (nats)")
    ax2.set_xlabel("step k")
    ax2.set_ylim(bottom=0)
    ax2.grid(alpha=0.3)
    return save_figure(fig, path, dpi=110)


def plot_ambiguity_map(codebook, amap, path: str | os.PathLike[str]) -> Path:
    """Draw :class:`~fg_motioncomm.codebooks.design.AmbiguityMap`: the steps proxy over viewpoints, and the confusions.

    Left: expected steps to a 0.95 decision (proxy) from each viewpoint of the grid (top view,
    trajectory frame; the codebook's plane is the line ``x = 0``), the nominal start marked.
    Right: the pairwise evidence ``E[a, b]`` per execution at the nominal start (dark: easily
    confused; the confusion proxy is ``softmax_b(-E[a, b])``).
    """
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 4.5), dpi=110, layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    steps = np.where(np.isfinite(amap.steps), amap.steps, np.nan)
    finite = steps[np.isfinite(steps)]
    norm = LogNorm(vmin=max(float(finite.min()), 0.5), vmax=max(float(finite.max()), 1.0)) if finite.size else None
    im = ax1.pcolormesh(amap.xs, amap.ys, steps, shading="nearest", cmap="viridis_r", norm=norm)
    fig.colorbar(im, ax=ax1, label="steps to P > 0.95 (proxy)")
    W = np.asarray(codebook.waypoints)
    ax1.plot(W[..., 0].ravel(), W[..., 1].ravel(), "k.", ms=3)
    c = W.reshape(-1, 3).mean(axis=0)
    ax1.plot([c[0] - 4.2], [c[1]], "r*", ms=12, label="nominal start")
    ax1.set_xlabel("x (m)")
    ax1.set_ylabel("y (m)")
    ax1.set_aspect("equal")
    ax1.set_title(f"{codebook.name}: where the classes are hard to tell apart")
    ax1.legend(loc="lower right", fontsize=8)
    names = codebook.class_names
    E = np.where(np.eye(len(names), dtype=bool), np.nan, np.maximum(amap.evidence, 1e-3))
    im2 = ax2.imshow(E, cmap="magma", norm=LogNorm(vmin=max(np.nanmin(E), 1e-3), vmax=max(np.nanmax(E), 1e-2)))
    ax2.set_xticks(range(len(names)), names, rotation=90, fontsize=7)
    ax2.set_yticks(range(len(names)), names, fontsize=7)
    ax2.set_xlabel("confused with")
    ax2.set_ylabel("sent")
    ax2.set_title("pairwise evidence per execution at the nominal start (nats)")
    fig.colorbar(im2, ax=ax2)
    return save_figure(fig, path)
