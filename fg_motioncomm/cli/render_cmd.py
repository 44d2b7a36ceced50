"""``fgmc render``: the camera view per step (GIF or MP4) and a top-down plot of an episode log."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc render``."""
    p.add_argument("log", help="fgmc-episode/1 log with truth.states (JSON)")
    p.add_argument("--out", required=True, help="animation to write: .gif (Pillow) or .mp4 (OpenCV)")
    p.add_argument("--plot", default=None, help="top-down plot PNG (default: <out stem>_topdown.png)")
    p.add_argument("--estimator", default="ekf", help="estimator whose hypotheses are drawn (default: ekf)")
    p.add_argument("--seed", type=int, default=0, help="seed of the re-rendered background and noise (default: 0)")
    p.add_argument("--fps", type=float, default=2.0, help="steps per second of the animation (default: 2)")


def run(args: argparse.Namespace) -> int:
    """Replay the log, render every step, write the animation and the plot."""
    from fg_motioncomm.cli.options import check_seed

    check_seed(args.seed)
    from fg_motioncomm.formats.episode import load_episode
    from fg_motioncomm.reporting.pictures import check_render_outputs, render_episode
    from fg_motioncomm.running.replay import replay

    log = load_episode(args.log)
    check_render_outputs(log, args.out, args.plot, args.fps)  # before the replay
    result = replay(log, estimator=args.estimator)
    anim, plot = render_episode(log, result.beliefs, args.out, plot=args.plot, seed=args.seed, fps=args.fps)
    print(f"wrote {anim} ({log.K + 1} frames, steps 0..{log.K}) and {plot}")
    return 0
