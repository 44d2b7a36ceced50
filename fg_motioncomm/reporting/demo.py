"""The files of ``fgmc demo``: one closed-loop episode's log, trace, probability plot, camera GIF and top-down plot."""

from __future__ import annotations

import os
from pathlib import Path

from fg_motioncomm.formats.episode import save_episode
from fg_motioncomm.formats.jsonio import write_json_atomic
from fg_motioncomm.formats.trace import trace_to_dict
from fg_motioncomm.reporting.pictures import render_episode
from fg_motioncomm.reporting.plots import plot_probabilities
from fg_motioncomm.running.closed_loop import ClosedLoopResult

#: File names inside the demo folder.
EPISODE_FILE, TRACE_FILE = "episode.json", "trace.json"
PROBABILITIES_FILE, CAMERA_FILE, TOPDOWN_FILE = "probabilities.png", "camera.gif", "topdown.png"


def write_demo(result: ClosedLoopResult, out_dir: str | os.PathLike[str], world: str = "") -> list[Path]:
    """Write a closed-loop episode's files into ``out_dir`` from the beliefs of the run itself.

    Parameters
    ----------
    result : ClosedLoopResult
        The episode; its beliefs are drawn as they were (nothing is replayed).
    out_dir : path
        Folder (created): ``episode.json`` (``fgmc-episode/1``), ``trace.json`` (``fgmc-trace/1``),
        ``probabilities.png``, ``camera.gif`` and ``topdown.png``.
    world : str
        World name for the figure title.

    Returns
    -------
    list of Path
        The files written, in the order above.
    """
    out = Path(out_dir)
    log = result.log
    save_episode(log, out / EPISODE_FILE)
    write_json_atomic(
        out / TRACE_FILE,
        trace_to_dict(result.estimator, log.codebook.class_names, result.beliefs, decoder=result.decoder.to_dict()),
    )
    where = f", {world} world" if world else ""
    title = f"{result.policy} + {result.estimator}{where}, true class {log.truth_class}"
    probs = plot_probabilities(
        result.beliefs, log.codebook.class_names, log.truth_class, out / PROBABILITIES_FILE, title
    )
    gif, topdown = render_episode(log, result.beliefs, out / CAMERA_FILE, plot=out / TOPDOWN_FILE)
    return [out / EPISODE_FILE, out / TRACE_FILE, probs, gif, topdown]
