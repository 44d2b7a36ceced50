"""Terminal table of the estimators against a particle reference (``fgmc compare --reference``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from fg_motioncomm.errors import InputError
from fg_motioncomm.metrics import mean_sem

if TYPE_CHECKING:
    from fg_motioncomm.running.compare import LogComparison


def reference_table(results: Sequence[LogComparison]) -> str:
    """One row per estimator: mean KL(reference || estimator) +- SE over logs, MAP agreement with the reference.

    Parameters
    ----------
    results : sequence of LogComparison
        Comparisons made with a reference (``compare_log(..., reference=...)``).

    Returns
    -------
    str
        The table, with a header line naming the reference's particles, time and smallest ESS.
    """
    if not results or any(r.reference is None for r in results):
        raise InputError("results: every comparison needs a reference (compare_log(..., reference=...))")
    refs = [r.reference for r in results if r.reference is not None]
    steps = np.array([r.steps for r in results], dtype=float)
    lines = [
        f"against the particle reference ({refs[0]['particles']} particles per class, "
        f"{np.mean([f['seconds'] for f in refs]):.1f} s per log, min ESS/N {min(f['min_ess'] for f in refs):.2f}):",
        f"{'estimator':<12} {'KL(ref||est), mean over logs':>30} {'MAP = reference MAP':>20}",
    ]
    for e in results[0].estimators:
        kl = np.array([f["kl"][e] for f in refs])
        m, se = mean_sem(kl)
        agree = float(np.sum([f["map_agreement"][e] * k for f, k in zip(refs, steps, strict=True)]) / steps.sum())
        lines.append(f"{e:<12} {f'{float(m):.4f} +- {float(se):.4f}':>30} {agree:>20.1%}")
    lines.append("(KL: mean over steps 1..K per log, then over logs +- standard error; MAP: share of all steps)")
    return "\n".join(lines)
