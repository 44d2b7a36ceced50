"""``fgmc experiment``: the paired evaluation of Sec. VI-B (episodes x policies x estimators x worlds).

Resumable: each finished arm episode is appended to ``OUT/results.jsonl`` at once; rerunning
the same command skips what is done. Ctrl-C stops the workers, writes ``summary.json`` for what
is done and exits with 130. At the end: ``summary.json`` (``fgmc-summary/1``), the figures
(``fgmc plot OUT`` redraws them) and the headline table.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time

from fg_motioncomm.cli.progress import Progress
from fg_motioncomm.estimators import DEFAULT_ESTIMATOR, ESTIMATORS  # light: names only

__all__ = ["Progress", "add_arguments", "run"]

#: Names repeated here so that --help stays fast (checked against the library in the tests).
from fg_motioncomm.cli.options import POLICIES  # noqa: E402

WORLDS = ("model", "physics")
SCHEDULER_RE = re.compile(r"^[a-z][a-z0-9+.-]*://\S+$")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc experiment``."""
    from fg_motioncomm.cli.options import add_decoder_options, add_planner_option

    p.add_argument("--codebook", default="paper", help="codebook file or built-in name (default: paper)")
    p.add_argument("--episodes", type=int, default=30, help="paired episodes per arm (default: 30)")
    p.add_argument(
        "--policies", default=",".join(POLICIES), help=f"comma-separated policies (default: {','.join(POLICIES)})"
    )
    add_decoder_options(p, estimator=False)
    add_planner_option(p)
    p.add_argument(
        "--estimators",
        default=None,
        help=f"comma-separated from {','.join(ESTIMATORS)}: one arm each, under the decoder (default: the decoder's, "
        f"{DEFAULT_ESTIMATOR} for default)",
    )
    p.add_argument(
        "--worlds", default="model", help=f"comma-separated from {','.join(WORLDS)}: one arm each (default: model)"
    )
    # the singular of the other commands, kept: one world, or a list as --worlds takes
    p.add_argument("--world", dest="worlds", help=argparse.SUPPRESS)
    p.add_argument("--steps", type=int, default=None, help="steps after initialisation (default: 30)")
    p.add_argument(
        "--message-length",
        type=int,
        default=None,
        help="send messages of L symbols (L R n steps) and add the channel metrics to the summary "
        "(docs/messages.md) (default: none, one class per episode)",
    )
    p.add_argument(
        "--executions-per-symbol",
        type=int,
        default=None,
        help="executions per symbol R of a message run (default: 1)",
    )
    p.add_argument("--seed", type=int, default=0, help="run seed; episode e uses child e of it (default: 0)")
    p.add_argument(
        "--workers",
        default=None,
        metavar="N|ADDRESS",
        help="local worker processes, or the address of a Dask scheduler to run on instead, e.g. tcp://host:8786 "
        f"(pip extra 'dask') (default: all cores, {os.cpu_count()})",
    )
    p.add_argument(
        "--out", required=True, help="run folder: results.jsonl, logs/, summary.json, figures and tables.md (required)"
    )


#: Set to 1 to show the progress line on a stream that is not a terminal (a log file, CI).
PROGRESS_ENV = "FGMC_PROGRESS"


def show_progress(stream) -> bool:
    """Whether to draw the progress line: on a terminal, or where ``FGMC_PROGRESS=1`` asks for it."""
    if os.environ.get(PROGRESS_ENV, "") == "1":
        return True
    return bool(getattr(stream, "isatty", lambda: False)())


def _names(value: str, option: str, allowed: tuple[str, ...]) -> tuple[str, ...]:
    from fg_motioncomm.errors import InputError

    names = tuple(v.strip() for v in value.split(","))
    if not names or any(not n for n in names):
        raise InputError(f"{option}: expected comma-separated names from {', '.join(allowed)}, got {value!r}")
    for n in names:
        if n not in allowed:
            raise InputError(f"{option}: unknown name {n!r} (choose from {', '.join(allowed)})")
    if len(set(names)) != len(names):
        raise InputError(f"{option}: a name is repeated in {value!r}")
    return names


def _check(args: argparse.Namespace) -> None:
    from fg_motioncomm.errors import InputError

    if args.message_length is None:
        from fg_motioncomm.cli.send_cmd import given_message_flag

        flag = given_message_flag(args)
        if flag is not None:
            raise InputError(f"{flag}: applies to a message run (--message-length), which this command does not run")
        args.steps = 30 if args.steps is None else args.steps
    else:
        if args.steps is not None:
            raise InputError("--steps: does not apply with --message-length (a message run has L R n steps)")
        if args.message_length < 1:
            raise InputError(f"--message-length: must be at least 1, got {args.message_length}")
        if args.executions_per_symbol is not None and args.executions_per_symbol < 1:
            raise InputError(f"--executions-per-symbol: must be at least 1, got {args.executions_per_symbol}")
        args.steps = 1  # replaced by L R n once the codebook is read
    for opt, value, low in (("--episodes", args.episodes, 1), ("--steps", args.steps, 1)):
        if value < low:
            raise InputError(f"{opt}: must be at least {low}, got {value}")
    args.scheduler = None
    if args.workers is not None:
        if SCHEDULER_RE.match(args.workers):
            args.scheduler, args.workers = args.workers, None
        elif args.workers.isdigit() and int(args.workers) >= 1:
            args.workers = int(args.workers)
        else:
            raise InputError(
                "--workers: expected a number of processes >= 1 or an address like tcp://host:8786, "
                f"got {args.workers!r}"
            )
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        raise InputError(f"--out: {args.out!r} exists and is not a folder")
    from fg_motioncomm.formats.jsonio import check_output_folder

    check_output_folder(args.out, "--out")


def run(args: argparse.Namespace) -> int:
    """Run (or resume) the experiment, then summarise, draw and print the headline table."""
    from fg_motioncomm.cli.options import check_seed, decoder_from, planner_from

    check_seed(args.seed)
    _check(args)
    decoder = decoder_from(args)
    planner = args.planner_spec = planner_from(args)
    policies = _names(args.policies, "--policies", POLICIES)
    given = args.estimators
    estimators = (decoder.estimator,) if given is None else _names(given, "--estimators", ESTIMATORS)
    worlds = _names(args.worlds, "--worlds", WORLDS)
    from fg_motioncomm.cli.send_cmd import check_hold_arguments, refuse_holds_without_a_message

    if args.message_length is None:
        refuse_holds_without_a_message(args, "--message-length")
    check_hold_arguments(args, policies)
    from fg_motioncomm.codebooks.check import load_checked_codebook
    from fg_motioncomm.reporting.summary import summarise_run
    from fg_motioncomm.reporting.tables import format_table, headline_rows
    from fg_motioncomm.running.experiment import ExperimentConfig, run_experiment

    codebook, _ = load_checked_codebook(args.codebook)
    R = args.executions_per_symbol or 1
    if args.message_length is not None:
        args.steps = args.message_length * R * codebook.n
    if "physics" in worlds:  # refuse a codebook the physics world cannot fly before any work
        from fg_motioncomm.running.world import make_world

        for m in range(codebook.M):
            make_world("physics", codebook, m)
        if args.message_length is not None:  # a message flies every class in one plane
            make_world("physics", codebook, 0, message=tuple(range(codebook.M)), steps_per_symbol=R * codebook.n)
    config = ExperimentConfig(
        codebook=codebook, episodes=args.episodes, policies=policies, estimators=estimators, worlds=worlds,
        steps=args.steps, seed=args.seed, iterations=planner.iterations, codebook_spec=str(args.codebook),
        message_length=args.message_length, executions_per_symbol=R, decoder=decoder,
        hold=planner.hold, hold_action=planner.hold_action, planner=planner,
    )  # fmt: skip
    err = sys.stderr
    progress = Progress(err)
    quiet = not show_progress(err)

    def on_start(outcome) -> None:
        if not quiet:
            arms = len(policies) * len(estimators) * len(worlds)
            where = f"Dask {args.scheduler}" if args.scheduler else f"{args.workers or os.cpu_count()} worker(s)"
            print(
                f"fgmc experiment: {arms} arms x {args.episodes} episodes x {args.steps} steps, codebook "
                f"{codebook.name}, seed {args.seed}, {where} -> {args.out}",
                file=err,
            )
            progress.start(outcome.total, outcome.done_before)

    def on_result(outcome, record) -> None:
        if not quiet:
            tag = f"e{record['episode']} {record['policy']}/{record['estimator']}/{record['world']}"
            skipped = " (skipped: initialisation or estimator failed)" if "error" in record else ""
            progress.update(outcome.finished, tag + skipped)

    if not quiet:
        from fg_motioncomm.cli.live import kernel_parts
        from fg_motioncomm.cli.progress import announce_compilation

        planning = "mcts" if any(p in ("mcts", "greedy") for p in policies) else None
        announce_compilation(err, *kernel_parts(planning, estimators, decoder.particles.enabled))
    t0 = time.perf_counter()
    try:
        outcome = run_experiment(
            config, args.out, workers=args.workers, scheduler=args.scheduler, on_result=on_result, on_start=on_start
        )
    except KeyboardInterrupt:
        progress.close()
        from fg_motioncomm.formats.results import CONFIG_FILE

        if not os.path.exists(os.path.join(args.out, CONFIG_FILE)):  # stopped before anything was written
            print("fgmc experiment: interrupted before the first arm episode", file=err)
            return 130
        summary = summarise_run(args.out)
        done = sum(a["episodes"] for a in summary["arms"]) + len(summary["skipped"])
        print(
            f"fgmc experiment: interrupted; {done} arm episode{' is' if done == 1 else 's are'} in "
            f"{args.out}/results.jsonl and summary.json; "
            "rerun the same command to resume",
            file=err,
        )
        return 130
    progress.close()
    summary = summarise_run(args.out)
    print(format_table(headline_rows(summary)))
    for arm in summary["arms"]:
        if "channel" in arm:
            from fg_motioncomm.reporting.tables import channel_line

            print(channel_line(arm))
    if summary["skipped"]:
        n = len(summary["skipped"])
        print(f"skipped (initialisation or estimator failed): {n} arm episodes, listed in summary.json")
    wall = time.perf_counter() - t0
    print(
        f"{outcome.finished} arm episodes run, {outcome.done_before} already done; {wall:.1f} s; "
        f"wrote {args.out}/summary.json"
    )
    from fg_motioncomm.reporting.figures import draw_all

    paths = draw_all(args.out)
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0
