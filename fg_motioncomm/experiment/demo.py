"""The main demo: one closed-loop episode of the paper scenario, its figures and camera GIF.

``fgmc demo`` runs it: physics world, MCTS planner, iSAM2 estimator by default.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief


def plot_probabilities(
    beliefs: list[GaussianMixtureBelief],
    class_names: tuple[str, ...],
    true_class: str | None,
    path: str | os.PathLike[str],
    title: str = "",
) -> Path:
    """Class probabilities and entropy against the step (the belief after k steps).

    Parameters
    ----------
    beliefs : list of GaussianMixtureBelief
        Beliefs after 0, 1, ..., K steps.
    class_names : tuple of str
    true_class : str or None
        Drawn thicker and marked in the legend.
    path : path
        PNG to write (atomically).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    W = np.array([b.weights for b in beliefs])
    H = np.array([b.entropy for b in beliefs])
    k = np.arange(len(beliefs))
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True, height_ratios=[2, 1])
    for i, name in enumerate(class_names):
        is_true = name == true_class
        ax1.plot(k, W[:, i], lw=2.6 if is_true else 1.4, label=f"{name} (true)" if is_true else name)
    ax1.axhline(0.95, color="0.6", ls=":", lw=1)
    ax1.set_ylim(-0.02, 1.02)
    ax1.set_ylabel("P(class)")
    ax1.legend(loc="upper left", frameon=False)
    ax1.grid(alpha=0.3)
    ax1.set_title(title)
    ax2.plot(k, H, color="k")
    ax2.set_ylabel("entropy (nats)")
    ax2.set_xlabel("step k")
    ax2.set_ylim(bottom=0)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    from fg_motioncomm.plots import save_figure

    out = save_figure(fig, path, dpi=110)
    plt.close(fig)
    return out
