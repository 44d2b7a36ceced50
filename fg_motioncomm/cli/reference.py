"""The options reference of ``docs/cli.md``, made from the parsers so that it cannot drift from ``--help``.

``python -m fg_motioncomm.cli.reference`` prints it; ``tests/test_cli_help.py`` checks that the
part of ``docs/cli.md`` between the two markers is exactly this text.
"""

from __future__ import annotations

import argparse
import re

BEGIN = "<!-- options: made by `python -m fg_motioncomm.cli.reference`; do not edit by hand -->"
END = "<!-- end of options -->"


def command_parsers() -> dict[str, argparse.ArgumentParser]:
    """Every command's parser by its name (``"run"``, ``"codebook show"``, ...), sub-commands walked."""
    from fg_motioncomm.cli.main import build_parser

    out: dict[str, argparse.ArgumentParser] = {}

    def walk(parser: argparse.ArgumentParser, prefix: str) -> None:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs and prefix:
            out[prefix] = parser
        for a in subs:
            for name, sub in a.choices.items():
                walk(sub, f"{prefix} {name}".strip())

    walk(build_parser(), "")
    return out


def _cell(text: str) -> str:
    return re.sub(r"\s+", " ", text).replace("|", "\\|").strip()


def _split_default(help_text: str) -> tuple[str, str]:
    """``("what it does", "its default")`` from a help text that ends ``(default: ...)``."""
    m = re.search(r"\s*\((default|required)(?::\s*(.*))?\)\s*$", help_text, re.S)
    if not m:
        return help_text, ""
    default = "required" if m.group(1) == "required" else (m.group(2) or "")
    return help_text[: m.start()], default


def option_rows(parser: argparse.ArgumentParser) -> list[tuple[str, str, str]]:
    """``(flags, default, what)`` per option and positional argument of one command (``-h`` and the
    old names kept for scripts, whose help is hidden, left out)."""
    rows = []
    for a in parser._actions:
        if isinstance(a, argparse._HelpAction | argparse._SubParsersAction) or a.help == argparse.SUPPRESS:
            continue
        if a.option_strings:
            flags = " / ".join(f"`{s}`" for s in a.option_strings if s.startswith("--"))
            if a.nargs != 0 and not isinstance(a, argparse.BooleanOptionalAction):
                meta = a.metavar if isinstance(a.metavar, str) else " ".join(a.metavar or ()) or a.dest.upper()
                flags += " " + ("|".join(map(str, a.choices)) if a.choices else meta)
        else:
            flags = f"`{a.metavar or a.dest.upper()}`"
        what, default = _split_default(a.help or "")
        rows.append((flags, default, what))
    return rows


def reference_markdown() -> str:
    """The generated options reference: one short table per command."""
    parts = [BEGIN]
    for name, parser in command_parsers().items():
        parts.append(f"\n### `fgmc {name}`\n\n{_cell(parser.description or '')}\n")
        parts.append("| option | default | what |\n|---|---|---|")
        for flags, default, what in option_rows(parser):
            parts.append(f"| {_cell(flags)} | {_cell(default)} | {_cell(what)} |")
    parts.append("\n" + END)
    return "\n".join(parts) + "\n"


def main() -> int:
    """Print the reference."""
    print(reference_markdown(), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
