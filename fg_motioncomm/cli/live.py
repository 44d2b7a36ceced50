"""The live closed-loop episode shared by ``fgmc run`` and ``fgmc demo``: options in, step table out.

The episode itself is the library's :func:`~fg_motioncomm.running.closed_loop.run_episode`;
this module only turns options into its parameters and prints :class:`~fg_motioncomm.reporting.tables.StepTable`
rows as the steps come.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from fg_motioncomm.estimators.decoder import DecoderSpec
    from fg_motioncomm.formats.codebook import Codebook
    from fg_motioncomm.models.camera import Camera
    from fg_motioncomm.planners import DPWParams
    from fg_motioncomm.running.closed_loop import ClosedLoopResult


def params_from(args: argparse.Namespace, hold: bool = False) -> DPWParams:
    """MCTS-DPW's settings of ``--planner`` for a search without or with (``hold``) the hold action."""
    from fg_motioncomm.cli.options import planner_from

    spec = getattr(args, "planner_spec", None) or planner_from(args)
    return spec.dpw(hold)


def pick_class(codebook: Codebook, given: str | None, seed: int) -> str:
    """``--class``, checked, or a class drawn from child 2 of the seed."""
    import numpy as np

    from fg_motioncomm.errors import InputError
    from fg_motioncomm.running.closed_loop import seed_sequence

    if given is None:
        rng = np.random.default_rng(seed_sequence(seed, 2))
        return codebook.class_names[int(rng.integers(codebook.M))]
    try:
        codebook.index(given)
    except InputError as err:
        raise InputError(f"--class: {err}") from None
    return given


def compile_first(policy: str, codebook: Codebook, decoder: DecoderSpec) -> None:
    """Compile the kernels with a throwaway one-step episode, so that no step's planning time counts the compilation.

    Called only when :func:`~fg_motioncomm.cli.progress.announce_compilation` said the kernels are
    not compiled yet; the episode of the command is not touched (its own seed, its own streams).
    """
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.planners import DPWParams
    from fg_motioncomm.running.closed_loop import run_episode

    try:
        run_episode(codebook, codebook.class_names[0], world="model", policy=policy, decoder=decoder, steps=1, seed=0,
                    params=DPWParams(iterations=8))  # fmt: skip
    except (InputError, RuntimeError):  # a start the model world cannot make: the episode compiles as it goes
        pass


def kernel_parts(policy: str | None, estimators: tuple[str, ...], particles: bool = False) -> tuple[str, ...]:
    """The compiled-kernel parts (``fg_motioncomm.running.warmup.KERNEL_MODULES``) a run of these uses.

    ``particles``: the decoder's class weights come from its samplers (``DecoderSpec.particles``).
    """
    parts = tuple(e for e in estimators if e in ("ekf", "isam2")) + (("particles",) if particles else ())
    return parts + (("planner",) if policy in ("mcts", "greedy") else ())


def run_live(
    args: argparse.Namespace,
    codebook: Codebook,
    true_class: str,
    decoder: DecoderSpec,
    out: TextIO | None = None,
    camera: Camera | None = None,
) -> ClosedLoopResult:
    """Run the episode of ``args`` (policy, world, steps, seed) with ``decoder``, printing the step table.

    ``camera`` is the receiver's (default: the paper's). With ``args.quiet`` the table is left out
    and a progress line (steps, rate, time left) goes
    to stderr once the episode takes more than a few seconds.
    """
    from fg_motioncomm.cli.progress import SHOW_AFTER_S, Progress, announce_compilation
    from fg_motioncomm.reporting.tables import StepTable
    from fg_motioncomm.running.closed_loop import run_episode

    out = sys.stdout if out is None else out
    table = StepTable(codebook.class_names, codebook.index(true_class))
    quiet = getattr(args, "quiet", False)
    if announce_compilation(sys.stderr, *kernel_parts(args.policy, (decoder.estimator,), decoder.particles.enabled)):
        compile_first(args.policy, codebook, decoder)
    if not quiet:
        print(
            f"policy {args.policy}, {decoder.describe()}, world {args.world}, codebook {codebook.name}, "
            f"true class {true_class}, seed {args.seed}",
            file=out,
        )
        head = table.header()
        print(head, file=out)
        print("-" * len(head), file=out, flush=True)
    progress = Progress(sys.stderr, "steps", show_after_s=SHOW_AFTER_S) if quiet else None

    def on_init(b) -> None:
        if progress is not None:
            progress.start(args.steps)
        else:
            print(table.row(0, None, None, b, None), file=out, flush=True)

    def on_step(rec) -> None:
        if progress is not None:
            progress.update(rec.k)
        else:
            print(table.row(rec.k, rec.u, rec.z, rec.belief, rec.plan.search_time_s), file=out, flush=True)

    try:
        return run_episode(
            codebook, true_class, world=args.world, policy=args.policy, decoder=decoder, steps=args.steps,
            seed=args.seed, params=params_from(args), on_init=on_init, on_step=on_step, camera=camera,
        )  # fmt: skip
    finally:
        if progress is not None:
            progress.close()
