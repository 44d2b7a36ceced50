"""``fgmc render``: the camera view per step (GIF or MP4) and a top-down plot of an episode log."""

from __future__ import annotations

import argparse

from fg_motioncomm.cli.options import add_decoder_options


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc render``."""
    p.add_argument("log", help="fgmc-episode/1 log with truth.states (JSON)")
    p.add_argument("--out", required=True, help="animation to write: .gif (Pillow) or .mp4 (OpenCV) (required)")
    p.add_argument("--plot", default=None, help="top-down plot PNG (default: <out stem>_topdown.png)")
    add_decoder_options(p, recorded=True)  # the decoder whose hypotheses are drawn
    p.add_argument("--seed", type=int, default=0, help="seed of the re-rendered background (default: 0)")
    p.add_argument("--fps", type=float, default=2.0, help="steps per second of the animation (default: 2)")


def run(args: argparse.Namespace) -> int:
    """Replay the log, render every step, write the animation and the plot."""
    import sys

    from fg_motioncomm.cli.live import kernel_parts
    from fg_motioncomm.cli.options import check_seed, decoder_from
    from fg_motioncomm.cli.progress import announce_compilation

    check_seed(args.seed)
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.episode import load_episode
    from fg_motioncomm.formats.jsonio import check_output_path
    from fg_motioncomm.reporting.pictures import check_render_outputs, render_episode
    from fg_motioncomm.running.replay import log_decoder, replay

    decoder_from(args)  # a bad --decoder or --estimator is refused before the log is read
    log = load_episode(args.log)
    try:
        spec = decoder_from(args, log_decoder(log))
    except InputError as err:
        raise InputError(f"{args.log}: {err}") from None
    out, plot = check_render_outputs(log, args.out, args.plot, args.fps)  # before the replay
    check_output_path(out, "out")
    check_output_path(plot, "plot")
    announce_compilation(sys.stderr, *kernel_parts(None, (spec.estimator,), spec.particles.enabled))
    result = replay(log, decoder=spec)
    anim, plot = render_episode(log, result.beliefs, out, plot=plot, seed=args.seed, fps=args.fps)
    print(f"wrote {anim} ({log.K + 1} frames, steps 0..{log.K}) and {plot}")
    return 0
