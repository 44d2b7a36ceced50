"""``fgmc replay``: run an estimator over a log, print a per-step table and the verdict, stream the trace."""

from __future__ import annotations

import argparse
import sys

from fg_motioncomm.cli.camera_file import add_camera_option
from fg_motioncomm.cli.options import add_decoder_options

#: A trace larger than this (bytes) is announced before the replay starts.
ANNOUNCE_TRACE_BYTES = 10e6


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc replay``."""
    p.add_argument("log", help="fgmc-episode/1 log (JSON)")
    add_decoder_options(p, recorded=True)
    p.add_argument(
        "--out",
        default=None,
        help="write the fgmc-trace/1 trace to this file, streamed as the replay runs; '-' writes it to stdout and the "
        "table to stderr (default: no trace, only the table)",
    )
    p.add_argument("--quiet", action="store_true", help="print only the final line, not the per-step table")
    add_camera_option(p, "the log's camera; with it, the log's mount is kept")


def run(args: argparse.Namespace) -> int:
    """Replay; the trace is written step by step, so that memory stays flat on a long log."""
    import dataclasses

    from fg_motioncomm.cli.camera_file import calibration_from, note_distortion
    from fg_motioncomm.cli.live import kernel_parts
    from fg_motioncomm.cli.options import decoder_from
    from fg_motioncomm.cli.progress import SHOW_AFTER_S, Progress, announce_compilation, size_text
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.episode import load_episode
    from fg_motioncomm.formats.jsonio import check_output_path
    from fg_motioncomm.formats.trace import TraceWriter, estimated_trace_bytes
    from fg_motioncomm.reporting.tables import replay_summary, replay_table
    from fg_motioncomm.running.replay import log_decoder, replay

    decoder_from(args)  # a bad --decoder or --estimator is refused before the log is read
    to_stdout = args.out == "-"
    if args.out is not None and not to_stdout:
        check_output_path(args.out, "out")
    calibration = calibration_from(args)
    log = load_episode(args.log)
    if calibration is not None:
        try:
            log = dataclasses.replace(log, camera=calibration.camera(log.camera.R_cb, log.camera.t_cb))
        except InputError as err:
            raise InputError(f"--camera: {args.log} does not fit the camera of {args.camera}: {err}") from None
        note_distortion(calibration, "the log's pixels are taken as its ideal pinhole's (logs hold undistorted pixels)")
    try:
        recorded = log_decoder(log)
    except InputError as err:
        raise InputError(f"{args.log}: {err}") from None
    spec = decoder_from(args, recorded)
    table_stream = sys.stderr if to_stdout else sys.stdout
    source = "given" if args.decoder is not None else ("the log's" if recorded is not None else "the log records none")
    if args.estimator is not None and args.decoder is None and recorded is not None:
        source = "the log's, estimator given"
    if not args.quiet:  # the trace records it too
        print(f"{spec.describe()}: {source}", file=table_stream, flush=True)
    announce_compilation(sys.stderr, *kernel_parts(None, (spec.estimator,), spec.particles.enabled))
    progress = Progress(sys.stderr, "steps", show_after_s=SHOW_AFTER_S)
    writer = None

    def on_step(belief) -> None:
        if belief.k == 0:
            progress.start(log.K)
            if writer is not None and not to_stdout:
                size = estimated_trace_bytes(belief, log.codebook.class_names, log.K)
                if size > ANNOUNCE_TRACE_BYTES:
                    print(f"writing the trace of {log.K + 1} steps to {args.out}: about {size_text(size)}",
                          file=sys.stderr, flush=True)  # fmt: skip
        if writer is not None:
            writer.write(belief)
        if belief.k:
            progress.update(belief.k)

    def run_replay():
        try:
            return replay(log, decoder=spec, on_step=on_step, keep_beliefs=False)
        except InputError as err:  # the options are checked: what is left is the log's (its initialisation)
            raise InputError(f"{args.log}: {err}") from None

    try:
        if args.out is None:
            result = run_replay()
        else:
            message = True if log.schedule is not None else None  # symbols may change their layout: trace/2
            with TraceWriter(
                sys.stdout if to_stdout else args.out, spec.estimator, log.codebook.class_names, message,
                decoder=spec.to_dict(),
            ) as w:
                writer = w
                result = run_replay()
    finally:
        progress.close()
    if result.symbols is not None:  # a message log: the per-symbol decisions, then the verdict on the last
        from fg_motioncomm.cli.send_cmd import symbol_line
        from fg_motioncomm.running.boundary import symbol_events

        sent = [log.codebook.index(c) for c in log.truth_message] if log.truth_message is not None else None
        for sym in [] if args.quiet else symbol_events(result.symbols):  # as the run printed them, late ones late
            print(symbol_line(log.codebook, sym, None if sent is None else sent[sym.index]), file=table_stream)
        names = log.codebook.class_names
        decoded = ",".join("_" if s.decoded is None else names[s.decoded] for s in result.symbols)
        print(f"decoded: {decoded}", file=table_stream)
        rate = log.schedule.code_rate if log.schedule is not None else None
        if rate is not None:  # a coded text: its blocks from every symbol's probabilities
            import numpy as np

            from fg_motioncomm.cli.send_cmd import block_report
            from fg_motioncomm.formats.text_code import decode_text

            L, M = log.schedule.symbols, log.codebook.M
            posteriors = np.full((L, M), 1.0 / M)  # a symbol the log stops before: no views, no say
            posteriors[: len(result.symbols)] = [s.posterior for s in result.symbols]
            if log.K < L * log.schedule.steps_per_symbol(log.codebook.n):
                print(f"the log stops after {log.K} of {L * log.schedule.steps_per_symbol(log.codebook.n)} steps: "
                      f"symbols {len(result.symbols)}-{L} are decoded from the views it has (none after it: "
                      "uniform)", file=table_stream)  # fmt: skip
            text, lines = block_report(log.codebook, posteriors, rate, spec.threshold, log.K)
            for line in [] if args.quiet else lines:
                print(line, file=table_stream)
            verdict = ""
            if sent is not None:  # the text sent: the truth's symbols decoded as if certain
                truth = decode_text(np.eye(M)[sent], M, rate)[0]
                verdict = "right; " if truth == text else "NOT the text sent; "
            print(f"decoded text: {text!r} ({verdict}U+FFFD marks a byte of an erased block)", file=table_stream)
    print(replay_summary(result) if args.quiet else replay_table(log, result), file=table_stream)
    if writer is not None and not to_stdout:
        print(f"wrote {args.out} ({size_text(writer.bytes_written)})", file=table_stream)
    return 0
