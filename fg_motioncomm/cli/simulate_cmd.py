"""``fgmc simulate``: sample one episode and write it as a ``fgmc-episode/1`` log."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc simulate``."""
    from fg_motioncomm.cli.camera_file import add_camera_option
    from fg_motioncomm.cli.options import add_episode_options

    p.add_argument(
        "--world",
        choices=["model", "physics"],
        default="model",
        help="world to sample from: model (the filter's equations) or physics (pymunk robots, rendered camera, "
        "OpenCV detection) (default: model)",
    )
    add_episode_options(p)
    add_camera_option(p, "the paper's camera")
    p.add_argument("--out", required=True, help="where to write the episode log (JSON) (required)")


def run(args: argparse.Namespace) -> int:
    """Simulate and write the log; prints one summary line (and progress on stderr when it takes a while)."""
    from fg_motioncomm.cli.options import check_seed

    check_seed(args.seed)
    import sys

    import numpy as np

    from fg_motioncomm.cli.camera_file import calibration_from, note_distortion
    from fg_motioncomm.cli.progress import SHOW_AFTER_S, Progress
    from fg_motioncomm.codebooks.check import load_checked_codebook
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.episode import save_episode
    from fg_motioncomm.formats.jsonio import check_output_path
    from fg_motioncomm.running.simulate import simulate_episode
    from fg_motioncomm.running.world import make_world

    if args.steps < 1:
        raise InputError(f"--steps: must be at least 1, got {args.steps}")
    check_output_path(args.out, "out")
    calibration = calibration_from(args)
    codebook, _ = load_checked_codebook(args.codebook)
    rng = np.random.default_rng(args.seed)
    true_class = args.true_class
    if true_class is None:
        true_class = codebook.class_names[int(rng.integers(codebook.M))]
    try:
        m = codebook.index(true_class)
    except InputError as err:
        raise InputError(f"--class: {err}") from None
    world = make_world(args.world, codebook, m, camera=None if calibration is None else calibration.camera())
    note_distortion(calibration, "the world simulates its ideal pinhole (pixels as undistorted detections)")
    progress = Progress(sys.stderr, "steps", show_after_s=SHOW_AFTER_S)
    progress.start(args.steps)
    try:
        log = simulate_episode(
            codebook, true_class, args.steps, rng, world=world, Q=world.Q, R=world.R, on_step=progress.update
        )
    finally:
        progress.close()
    save_episode(log, args.out)
    missing = sum(z is None for z in log.observations)
    print(
        f"wrote {args.out}: codebook {codebook.name}, class {true_class}, {log.K} steps "
        f"({missing} without observation), world {args.world}, seed {args.seed}"
    )
    return 0
