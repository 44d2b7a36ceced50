"""``fgmc decoder show`` / ``fgmc decoder check``: print a decoder spec to copy and edit, or validate one."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``fgmc decoder``."""
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show_help = "print a decoder (a preset or a file) as a complete fgmc-decoder/1 object, to copy and edit"
    show = sub.add_parser("show", help=show_help, description=show_help)
    show.add_argument(
        "decoder", metavar="NAME|FILE", help="a preset (default, paper, ekf-twin) or a fgmc-decoder/1 file"
    )
    show.add_argument("--out", default=None, help="write it to this file instead of printing it (default: print)")
    check_help = "validate a fgmc-decoder/1 file (exit 2 with the field at fault) and say how it differs from default"
    check = sub.add_parser("check", help=check_help, description=check_help)
    check.add_argument("decoder", metavar="FILE", help="a fgmc-decoder/1 file (or a preset name)")


def run(args: argparse.Namespace) -> int:
    """Show or check the decoder."""
    import sys

    from fg_motioncomm.estimators.decoder import DEFAULT_DECODER, decoder_json, resolve_decoder, save_decoder
    from fg_motioncomm.formats.jsonio import check_output_path

    if args.action == "show" and args.out is not None:
        check_output_path(args.out, "out")
    spec = resolve_decoder(args.decoder)
    if args.action == "show":
        if args.out is None:
            sys.stdout.write(decoder_json(spec))
        else:
            save_decoder(spec, args.out)
            print(f"wrote {args.out}")
        return 0
    diff = DEFAULT_DECODER.differences(spec)
    print(f"{args.decoder}: a valid fgmc-decoder/1 decoder {spec.name!r}, estimator {spec.estimator}")
    print("same settings as the default preset" if not diff else "differs from the default preset in:")
    for line in diff:
        print(f"  {line}")
    return 0
