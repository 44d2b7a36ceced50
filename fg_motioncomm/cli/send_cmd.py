"""``fgmc send "TEXT"``: send a text as a symbol stream in a closed-loop episode and print what was decoded.

The text's UTF-8 bytes go out in base ``C`` (``C`` = the codebook's classes), each byte as a
fixed number of digits, most significant first, digit ``d`` being the codebook's ``d``-th class
(``docs/messages.md``). ``fgmc run --message`` runs the same episode for a list of classes;
both print the step table, a line per symbol as it closes and the decoded message.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from fg_motioncomm.estimators.decoder import DecoderSpec
    from fg_motioncomm.formats.codebook import Codebook
    from fg_motioncomm.geometry import Array
    from fg_motioncomm.models.camera import Camera
    from fg_motioncomm.running.message import MessageResult

#: Mark of an erased symbol in the printed message.
ERASED = "_"


def add_message_options(p: argparse.ArgumentParser) -> None:
    """``--executions-per-symbol``: how long each symbol is flown."""
    p.add_argument(
        "--executions-per-symbol",
        type=int,
        default=None,
        help="executions of the trajectory per symbol, R (R n steps per symbol) (default: 1)",
    )


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc send``."""
    from fg_motioncomm.cli.camera_file import add_camera_option
    from fg_motioncomm.cli.options import POLICIES, add_decoder_options, add_planner_option
    from fg_motioncomm.formats.text_code import DEFAULT_CODE_RATE

    p.add_argument("text", help="the text to send (its UTF-8 bytes in base C, coded at --code-rate)")
    p.add_argument("--world", choices=["model", "physics"], default="model", help="world (default: model)")
    p.add_argument("--policy", choices=POLICIES, default="mcts", help="receiver policy (default: mcts)")
    add_decoder_options(p)
    add_planner_option(p)
    p.add_argument(
        "--codebook", default="paper", help="codebook file or built-in name: paper, separable (default: paper)"
    )
    add_message_options(p)
    p.add_argument(
        "--code-rate",
        default=None,
        metavar="RATE",
        help="data digits per symbol sent: blocks of 2 bytes coded with parity symbols and decoded from every "
        "symbol's class probabilities (docs/messages.md, 'Coded text'); 1 sends the bytes uncoded, digit by digit "
        f"(default: 1/{round(1 / DEFAULT_CODE_RATE)})",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    add_camera_option(p, "the paper's camera")
    p.add_argument(
        "--out", default=None, help="write the episode as a fgmc-episode/1 log (JSON) (default: not written)"
    )
    p.add_argument("--quiet", action="store_true", help="print only the symbols and the decoded text")


def executions_from(args: argparse.Namespace) -> int:
    """``--executions-per-symbol``, checked (1 when not given)."""
    from fg_motioncomm.errors import InputError

    R = 1 if args.executions_per_symbol is None else args.executions_per_symbol
    if R < 1:
        raise InputError(f"--executions-per-symbol: must be at least 1, got {R}")
    return R


def code_rate_from(args: argparse.Namespace) -> float:
    """``--code-rate`` (a number or a fraction such as ``1/3``), checked; the default when not given."""
    from fractions import Fraction

    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.text_code import DEFAULT_CODE_RATE, MIN_CODE_RATE

    value = getattr(args, "code_rate", None)
    if value is None:
        return DEFAULT_CODE_RATE
    text = str(value).strip()
    try:
        rate = float(Fraction(text))
    except (ValueError, ZeroDivisionError):
        rate = math.nan
    if not MIN_CODE_RATE <= rate <= 1.0:  # NaN fails too
        raise InputError(
            f"--code-rate: expected a number in [1/{round(1 / MIN_CODE_RATE)}, 1] such as 1/3 or 0.5, got {text!r}"
        )
    return rate


def symbol_line(codebook: Codebook, sym, sent: int | None) -> str:
    """One symbol's line: ``symbol 3: sent narrow -> narrow since step 2 (P = 0.970 at its end), right``.

    A late decision reads ``... at step 7 (P = ..., 2 steps after its end, ...)``, an erasure
    ``... -> erased (most probable ..., P = ... at its end)``.
    """
    from fg_motioncomm.metrics import probability_text

    names = codebook.class_names
    head = f"symbol {sym.index + 1}: "
    head += "" if sent is None else f"sent {names[sent]} -> "
    d = sym.decision
    if d is None:
        m = int(sym.posterior.argmax())
        return head + f"erased (most probable {names[m]}, P = {probability_text(sym.posterior[m])} at its end)"
    verdict = "" if sent is None else (", right" if d.class_index == sent else ", WRONG")
    after = d.step - sym.steps
    if after <= 0:
        return head + f"{d.class_name} since step {d.step} (P = {probability_text(d.probability)} at its end){verdict}"
    late = f", {after} step{'' if after == 1 else 's'} after its end, from the views after it"
    return head + f"{d.class_name} at step {d.step} (P = {probability_text(d.probability)}{late}){verdict}"


def message_summary(codebook: Codebook, result: MessageResult, coded: bool = False) -> str:
    """The decoded symbols (erasures ``_``), the counts and the goodput of the episode.

    ``coded``: the symbols are a coded text, and their goodput counts the parity symbols as data.
    """
    names = codebook.class_names
    decoded = ",".join(ERASED if d is None else names[d] for d in result.decoded)
    L, K = len(result.message), len(result.steps)
    right = result.symbols_correct
    wrong = L - right - result.erasures
    from fg_motioncomm.running.message import STEP_SECONDS

    seconds = K * STEP_SECONDS
    rate = right * math.log2(codebook.M) / (seconds / 60.0) if seconds else 0.0
    per = " of symbols (parity counted as data)" if coded else ""
    return (
        f"decoded: {decoded}\n"
        f"{L} symbols: {right} right, {wrong} wrong, {result.erasures} erased; {K} sender steps "
        f"({seconds:.0f} s): {rate:.2f} bits per minute{per}"
    )


def run_message_live(
    args: argparse.Namespace,
    codebook: Codebook,
    message: tuple[int, ...],
    out: TextIO,
    decoder: DecoderSpec,
    camera: Camera | None,
) -> MessageResult:
    """Run the message episode of ``args`` with ``decoder``; prints the step table (unless ``--quiet``), each symbol."""
    from fg_motioncomm.cli.live import compile_first, kernel_parts, params_from
    from fg_motioncomm.cli.progress import SHOW_AFTER_S, Progress, announce_compilation
    from fg_motioncomm.reporting.tables import StepTable
    from fg_motioncomm.running.message import message_episode

    R = executions_from(args)
    S = R * codebook.n
    table = StepTable(codebook.class_names, message[0])
    if announce_compilation(sys.stderr, *kernel_parts(args.policy, (decoder.estimator,), decoder.particles.enabled)):
        compile_first(args.policy, codebook, decoder)
    names = codebook.class_names
    print(
        f"policy {args.policy}{receiver_mode(args)}, {decoder.describe()}, world {args.world}, codebook "
        f"{codebook.name}, {len(message)} symbols x {R} execution(s) = {len(message) * S} steps, seed {args.seed}",
        file=out,
    )
    print(f"message: {','.join(names[c] for c in message)}", file=out, flush=True)
    if not args.quiet:
        head = table.header()
        print(head, file=out)
        print("-" * len(head), file=out, flush=True)
    # --quiet hides the step table; a long run (the physics world) still shows how far it is
    progress = Progress(sys.stderr, "steps", show_after_s=SHOW_AFTER_S) if args.quiet else None
    if progress is not None:
        progress.start(len(message) * S)

    def on_init(b) -> None:
        if not args.quiet:
            print(table.row(0, None, None, b, None), file=out, flush=True)

    def on_step(rec) -> None:
        if progress is not None:
            progress.update(rec.k)
        else:
            print(table.row(rec.k, rec.u, rec.z, rec.belief, rec.plan.search_time_s), file=out, flush=True)

    def on_symbol(sym) -> None:
        if progress is not None and progress.tty and progress._drawn:
            progress.close()  # the symbol's line below the bar, not over it
        print(symbol_line(codebook, sym, message[sym.index]), file=out, flush=True)
        if sym.index + 1 < len(message):
            table.true_index = message[sym.index + 1]

    try:
        return message_episode(
            codebook, message, world=args.world, policy=args.policy, decoder=decoder,
            executions_per_symbol=R, seed=args.seed, camera=camera, on_init=on_init,
            params=params_from(args, hold=hold_action_from(args)),  # hold with hold_action is refused
            on_step=on_step, on_symbol=on_symbol, hold=hold_from(args), hold_action=hold_action_from(args),
        )  # fmt: skip
    finally:
        if progress is not None:
            progress.close()


def receiver_mode(args: argparse.Namespace) -> str:
    """``" (holding)"``, ``" (holding by choice)"`` or ``""`` (moving) for the header line."""
    if hold_from(args):
        return " (holding)"
    return " (holding by choice)" if hold_action_from(args) else ""


def given_message_flag(args: argparse.Namespace) -> str | None:
    """``--executions-per-symbol`` if it was given, else ``None``."""
    return "--executions-per-symbol" if getattr(args, "executions_per_symbol", None) is not None else None


def _planner(args: argparse.Namespace):
    from fg_motioncomm.cli.options import planner_from

    return getattr(args, "planner_spec", None) or planner_from(args)


def hold_from(args: argparse.Namespace) -> bool:
    """The planner's ``hold``: the receiver holds still through the whole message."""
    return bool(_planner(args).hold)


def hold_action_from(args: argparse.Namespace) -> bool:
    """The planner's ``hold_action``, or ``running.receiver.default_hold_action`` for ``args.policy``."""
    from fg_motioncomm.running.receiver import default_hold_action

    value = _planner(args).hold_action
    if value is not None:
        return bool(value)
    return default_hold_action(hold_from(args), (args.policy,))


def refuse_holds_without_a_message(args: argparse.Namespace, where: str) -> None:
    """A planner that asks for ``hold`` or ``hold_action`` where no message is flown is refused, not ignored."""
    from fg_motioncomm.errors import InputError

    spec = _planner(args)
    for key in ("hold", "hold_action"):
        if getattr(spec, key):
            raise InputError(f"--planner: {key}: applies to a message ({where}), which this command does not run")


def check_hold_arguments(args: argparse.Namespace, policies: tuple[str, ...]) -> None:
    """A planner's ``hold_action`` needs a search among ``policies`` (the spec refuses it with ``hold``)."""
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.running.receiver import SEARCHES

    if _planner(args).hold_action and not set(SEARCHES) & set(policies):
        raise InputError(
            "--planner: hold_action: only the searches (mcts, greedy) choose to hold; the policy is "
            + ", ".join(policies)
        )


def check_message_arguments(args: argparse.Namespace) -> DecoderSpec:
    """Checks shared by ``send`` and ``run --message``; returns the decoder."""

    from fg_motioncomm.cli.options import check_decoding_arguments, check_seed

    check_seed(args.seed)
    executions_from(args)
    check_hold_arguments(args, (args.policy,))
    return check_decoding_arguments(args)


def finish(args: argparse.Namespace, result: MessageResult, codebook: Codebook, out: TextIO) -> None:
    """Print the summary (a hint when symbols were erased), the verdict line of ``fgmc replay``; write ``--out``."""
    from fg_motioncomm.reporting.tables import final_line
    from fg_motioncomm.running.message import last_symbol_verdict

    print(message_summary(codebook, result), file=out)
    verdict = last_symbol_verdict(result.log, result.symbols, result.beliefs, result.restarts, result.decoder.threshold)
    print(final_line(verdict, result.beliefs[-1].entropy, [s.estimator_s for s in result.steps]), file=out)
    if result.erasures:
        R = result.log.schedule.executions_per_symbol if result.log.schedule is not None else 1
        print(
            f"hint: {result.erasures} of {len(result.message)} symbols erased (no class above the threshold at "
            f"their end); flying each symbol more times (--executions-per-symbol {R + 1} or more"
            f"{' of fgmc send or fgmc experiment' if getattr(args, 'command', None) == 'run' else ''}) gives the "
            "receiver more views of it (docs/messages.md)",
            file=out,
        )
    write_out(args, result, out)


def write_out(args: argparse.Namespace, result: MessageResult, out: TextIO) -> None:
    """Write the episode's log to ``--out``, if given."""
    if args.out:
        from fg_motioncomm.formats.episode import save_episode

        save_episode(result.log, args.out)
        print(f"wrote {args.out}", file=out)


def prepare(args: argparse.Namespace):
    """Output path, camera and codebook of a message command (checked before any work)."""
    from fg_motioncomm.cli.camera_file import calibration_from, note_distortion
    from fg_motioncomm.codebooks.check import load_checked_codebook
    from fg_motioncomm.formats.jsonio import check_output_path

    if args.out is not None:
        check_output_path(args.out, "out")
    calibration = calibration_from(args)
    codebook, _ = load_checked_codebook(args.codebook)
    note_distortion(calibration, "the world simulates its ideal pinhole (pixels as undistorted detections)")
    camera = None if calibration is None else calibration.camera()
    return codebook, camera


def check_flyable(args: argparse.Namespace, codebook: Codebook, message: tuple[int, ...]) -> None:
    """Refuse, before any work, a message the world cannot fly (the physics world's one vertical plane)."""
    from fg_motioncomm.running.world import make_world

    make_world(args.world, codebook, message[0], message=message, steps_per_symbol=executions_from(args) * codebook.n)


def run(args: argparse.Namespace) -> int:
    """Send the text; print the symbols as they are decoded, then the decoded text."""
    decoder = check_message_arguments(args)
    rate = code_rate_from(args)
    from fg_motioncomm.errors import InputError
    from fg_motioncomm.formats.text_code import text_from_symbols

    if not args.text:
        raise InputError("text: expected a non-empty text, got ''")
    codebook, camera = prepare(args)
    message, framing = framing_of(args.text, codebook.M, rate)
    check_flyable(args, codebook, message)
    out = sys.stdout
    data = args.text.encode("utf-8")
    listed = " ".join(str(b) for b in data)
    print(f"text {args.text!r}: {len(data)} bytes ({listed}), {framing} -> {len(message)} symbols", file=out)
    result = run_message_live(args, codebook, message, out, decoder, camera)
    if rate >= 1.0:
        text = text_from_symbols(result.decoded, codebook.M)
        finish(args, result, codebook, out)
        what = "a byte with an erased or impossible digit"
    else:
        text = print_blocks(args, result, codebook, rate, out)
        what = "a byte of an erased block"
    verdict = "right" if text == args.text else "NOT the text sent"
    print(f"decoded text: {text!r} ({verdict}; U+FFFD marks {what})", file=out)
    return 0


def framing_of(text: str, n_classes: int, rate: float) -> tuple[tuple[int, ...], str]:
    """The symbols that send ``text`` at code ``rate`` (1: uncoded) and a phrase saying how."""
    from fg_motioncomm.formats import text_code
    from fg_motioncomm.formats.text_code import digits_per_byte, text_to_symbols

    C = int(n_classes)
    if rate >= 1.0:
        return text_to_symbols(text, C), f"{digits_per_byte(C)} base-{C} digits per byte, uncoded"
    sizes = text_code.block_sizes(len(text.encode("utf-8")))
    k, n = text_code.data_digits(sizes[0], C), text_code.block_length(sizes[0], C, rate)
    phrase = (
        f"{len(sizes)} block{'s' if len(sizes) > 1 else ''} of {sizes[0]} byte{'s' if sizes[0] > 1 else ''}, "
        f"{'each ' if len(sizes) > 1 else ''}{k} base-{C} data digits + {n - k} parity (code rate {k}/{n})"
    )
    if sizes[-1] != sizes[0]:
        k1, n1 = text_code.data_digits(sizes[-1], C), text_code.block_length(sizes[-1], C, rate)
        phrase += f", the last of {sizes[-1]} byte: {k1} + {n1 - k1}"
    return text_code.encode_text(text, C, rate), phrase


def print_blocks(args: argparse.Namespace, result: MessageResult, codebook: Codebook, rate: float, out: TextIO) -> str:
    """Soft-decode a coded text, print a line per block and the text's goodput, write ``--out``; the text.

    The log written records the code (``schedule.code_rate``), so that ``fgmc replay`` decodes the text too.
    """
    import dataclasses

    import numpy as np


    print(message_summary(codebook, result, coded=True), file=out)
    posteriors = np.array([s.posterior for s in result.symbols])
    threshold = result.decoder.threshold
    text, lines = block_report(codebook, posteriors, rate, threshold, len(result.steps))
    for line in lines:
        print(line, file=out)
    schedule = result.log.schedule
    if schedule is not None:
        log = dataclasses.replace(result.log, schedule=dataclasses.replace(schedule, code_rate=rate))
        result = dataclasses.replace(result, log=log)
    write_out(args, result, out)
    return text


def block_report(
    codebook: Codebook, posteriors: Array, rate: float, threshold: float, steps: int
) -> tuple[str, list[str]]:
    """The decoded text of a coded message and its lines: one per block, the text's goodput, a hint if erased.

    Parameters
    ----------
    codebook : Codebook
    posteriors : ndarray, shape (N, M)
        Every symbol's class probabilities at its end, in the order sent (uniform for a symbol
        not flown).
    rate : float
        The code rate.
    threshold : float
        A block is decided when its most probable value is above it.
    steps : int
        Sender steps flown after the initialisation (7 s each), for the goodput.
    """
    from fg_motioncomm.formats.text_code import decode_text
    from fg_motioncomm.metrics import probability_text, threshold_text

    text, blocks = decode_text(posteriors, codebook.M, rate, threshold)
    lines = []
    for i, blk in enumerate(blocks):
        value = int(blk.value).to_bytes(blk.n_bytes, "big")
        mixed = "" if len(blocks) == 1 else ", interleaved"
        head = f"block {i + 1} of {len(blocks)} ({len(blk.positions)} symbols{mixed}): "
        if blk.decided:
            lines.append(head + f"{value!r} (P = {blk.probability:.4f}), decided")
        else:
            p, t = probability_text(blk.probability, threshold), threshold_text(threshold)
            lines.append(head + f"erased (most probable {value!r}, P = {p}, not above {t})")
    decided = [b for b in blocks if b.decided]
    bits = 8 * sum(b.n_bytes for b in decided)
    from fg_motioncomm.running.message import STEP_SECONDS

    seconds = steps * STEP_SECONDS
    lines.append(
        f"{len(decided)} of {len(blocks)} blocks decided: {bits} bits in {steps} sender steps ({seconds:.0f} s): "
        f"{bits / (seconds / 60.0) if seconds else 0.0:.2f} bits per minute of text"
    )
    if len(decided) < len(blocks):
        lines.append(
            f"hint: {len(blocks) - len(decided)} of {len(blocks)} blocks erased (no value above the threshold); a "
            f"lower code rate (--code-rate 1/{round(1 / rate) + 1}) or flying each symbol more times "
            "(--executions-per-symbol 2) gives the receiver more evidence per block (docs/messages.md)"
        )
    return text, lines
