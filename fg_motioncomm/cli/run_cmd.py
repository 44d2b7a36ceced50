"""``fgmc run``: one closed-loop episode (initialise, then plan -> act -> observe -> update)."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fg_motioncomm.estimators.decoder import DecoderSpec

from fg_motioncomm.cli.options import POLICIES


def add_episode_arguments(p: argparse.ArgumentParser, world_default: str) -> None:
    """The options ``fgmc run`` and ``fgmc demo`` share: world, policy, decoder, codebook, class, steps, seed."""
    from fg_motioncomm.cli.options import add_decoder_options, add_episode_options, add_planner_option

    p.add_argument(
        "--world", choices=["model", "physics"], default=world_default, help=f"world (default: {world_default})"
    )
    p.add_argument("--policy", choices=POLICIES, default="mcts", help="receiver policy (default: mcts)")
    add_decoder_options(p)
    add_planner_option(p)
    add_episode_options(p)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc run``."""
    from fg_motioncomm.cli.camera_file import add_camera_option

    add_episode_arguments(p, "model")
    p.set_defaults(steps=None, executions_per_symbol=None)  # steps: 30, or n per symbol with --message
    p.add_argument(
        "--message",
        default=None,
        help="send this list of classes, CLASS,CLASS,..., one execution each, instead of one class for --steps "
        "(docs/messages.md; `fgmc send` and `fgmc experiment --message-length` fly more executions per symbol) "
        "(default: none)",
    )
    add_camera_option(p, "the paper's camera")
    p.add_argument(
        "--out", default=None, help="write the episode as a fgmc-episode/1 log (JSON) (default: not written)"
    )
    p.add_argument("--quiet", action="store_true", help="print only the final summary (and a progress line on stderr)")


def check_episode_arguments(args: argparse.Namespace) -> DecoderSpec:
    """Check the shared options before any work; returns the decoder they give.

    Options that do not apply to the chosen policy are refused.
    """
    from fg_motioncomm.cli.options import check_decoding_arguments, check_seed
    from fg_motioncomm.errors import InputError

    check_seed(args.seed)
    if args.steps is None:
        args.steps = 30
    if args.steps < 1:
        raise InputError(f"--steps: must be at least 1, got {args.steps}")
    decoder = check_decoding_arguments(args)
    from fg_motioncomm.cli.send_cmd import refuse_holds_without_a_message

    refuse_holds_without_a_message(args, "--message of fgmc run, or fgmc send")
    return decoder


def run_message(args: argparse.Namespace) -> int:
    """``fgmc run --message``: the message episode of ``fgmc send``, for a list of classes."""
    from fg_motioncomm.cli.send_cmd import check_flyable, check_message_arguments, finish, prepare, run_message_live
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.running.message import parse_message

    for dest, flag in (("steps", "--steps"), ("true_class", "--class")):
        if getattr(args, dest) is not None:
            raise InputError(f"{flag}: does not apply with --message (the message sets the classes and the steps)")
    decoder = check_message_arguments(args)
    codebook, camera = prepare(args)
    message = parse_message(args.message, codebook)
    check_flyable(args, codebook, message)
    result = run_message_live(args, codebook, message, sys.stdout, decoder, camera)
    finish(args, result, codebook, sys.stdout)
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the episode; prints one table row per step as it is taken, then a summary."""
    if args.message is not None:
        return run_message(args)
    decoder = check_episode_arguments(args)
    import time

    from fg_motioncomm.cli.camera_file import calibration_from, note_distortion
    from fg_motioncomm.cli.live import pick_class, run_live
    from fg_motioncomm.codebooks.check import load_checked_codebook
    from fg_motioncomm.formats.episode import save_episode
    from fg_motioncomm.formats.jsonio import check_output_path
    from fg_motioncomm.reporting.tables import closed_loop_summary

    if args.out is not None:
        check_output_path(args.out, "out")
    calibration = calibration_from(args)
    codebook, _ = load_checked_codebook(args.codebook)
    true_class = pick_class(codebook, args.true_class, args.seed)
    out = sys.stdout
    note_distortion(calibration, "the world simulates its ideal pinhole (pixels as undistorted detections)")
    camera = None if calibration is None else calibration.camera()
    t0 = time.perf_counter()
    result = run_live(args, codebook, true_class, decoder, out, camera=camera)
    elapsed = time.perf_counter() - t0
    print(closed_loop_summary(result, elapsed), file=out)
    if not args.quiet:
        print("(* = MAP class is the true class)", file=out)
    if args.out:
        save_episode(result.log, args.out)
        print(f"wrote {args.out}", file=out)
    return 0
