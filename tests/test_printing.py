"""What the commands print is true: probabilities against thresholds, erased symbols, quiet replays, usage."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from fg_motioncomm.cli.main import main
from fg_motioncomm.formats.codebook import paper_codebook
from fg_motioncomm.metrics import probability_text, threshold_text


@pytest.mark.parametrize(
    ("p", "threshold", "text"),
    [
        (0.991, 0.95, "0.991"),
        (0.99999995, 0.9999999, "0.99999995"),  # 1.000 would read above 1, and not be the number
        (0.95004, 0.95, "0.95004"),  # 0.950 would read "not above"
        (0.9499, 0.95, "0.950"),  # 0.950 is not above 0.95: true as printed
        (0.9999996, None, "0.9999996"),
        (1.0, None, "1.000"),
        (1e-9, None, "0.000000001"),
        (0.0, None, "0.000"),
    ],
)
def test_a_probability_prints_with_the_digits_it_needs_to_stay_true(p: float, threshold, text: str) -> None:
    assert probability_text(p, threshold) == text


def test_a_threshold_prints_as_given() -> None:
    assert [threshold_text(t) for t in (0.95, 0.9999999, 0.5)] == ["0.95", "0.9999999", "0.5"]


def test_an_erased_symbol_prints_three_decimals_as_a_decided_one() -> None:
    from fg_motioncomm.cli.send_cmd import symbol_line
    from fg_motioncomm.metrics import Decision
    from fg_motioncomm.running.boundary import SymbolDecoding

    cb = paper_codebook()
    erased = SymbolDecoding(0, 0, 5, np.array([0.6, 0.3, 0.1]), None)
    assert symbol_line(cb, erased, 0) == "symbol 1: sent wide -> erased (most probable wide, P = 0.600 at its end)"
    decided = SymbolDecoding(1, 5, 5, np.array([0.02, 0.97, 0.01]), Decision("narrow", 1, 0.97, 2))
    assert symbol_line(cb, decided, 1) == "symbol 2: sent narrow -> narrow since step 2 (P = 0.970 at its end), right"


@pytest.fixture(scope="module")
def message_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("printing") / "m.json"
    assert main(["run", "--message", "wide,narrow,tilted", "--estimator", "ekf", "--policy", "random", "--quiet",
                 "--out", str(out)]) == 0  # fmt: skip
    return out


def test_a_quiet_replay_of_a_message_prints_the_decoded_list_and_the_verdict_only(
    message_log: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    assert main(["replay", str(message_log), "--quiet"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split(":")[0] for line in lines] == ["decoded", "final"], lines


def test_run_message_ends_with_the_verdict_line_its_replay_prints(
    message_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capsys.readouterr()
    assert main(["run", "--message", "wide,narrow,tilted", "--estimator", "ekf", "--policy", "random", "--quiet"]) == 0
    run_final = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("final:"))
    assert main(["replay", str(message_log), "--quiet"]) == 0
    replay_final = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("final:"))
    strip = re.compile(r"; [0-9.]+ ms per step \(median\)$")
    assert strip.sub("", run_final) == strip.sub("", replay_final)


def test_a_verdict_against_a_high_threshold_reads_true(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "l.json"
    assert main(["run", "--steps", "12", "--estimator", "ekf", "--policy", "stay", "--seed", "3", "--quiet",
                 "--out", str(log)]) == 0  # fmt: skip
    for threshold in ("0.9999999", "0.999999999999", "0.5"):
        capsys.readouterr()
        assert main(["replay", str(log), "--decoder", f"default,threshold={threshold}", "--quiet"]) == 0
        final = capsys.readouterr().out.strip().splitlines()[-1]
        m = re.search(r"P = (\S+?),? (>|not above) (\S+?)[ ;]", final)
        assert m is not None, final
        p, t = float(m.group(1)), float(m.group(3))
        assert t == float(threshold) and (p > t) == (m.group(2) == ">"), final
        assert m.group(1) != "1.000" or "decoded" not in final or p == 1.0


def test_a_bad_option_prints_the_commands_usage(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["run", "--bogus"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: fgmc run ") and "fgmc run: error: unrecognized arguments: --bogus" in err
    with pytest.raises(SystemExit):
        main(["codebook", "show", "paper", "--bogus"])
    assert capsys.readouterr().err.startswith("usage: fgmc codebook show ")


def test_the_lazy_api_shows_in_dir() -> None:
    import fg_motioncomm

    assert {"Receiver", "replay", "__version__"} <= set(dir(fg_motioncomm))


def test_the_top_level_help_names_what_codebook_does(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["--help"])
    line = next(line for line in capsys.readouterr().out.splitlines() if line.strip().startswith("codebook"))
    assert all(word in line for word in ("check", "show", "analyze", "design"))


def test_a_long_unicode_codebook_name_draws_without_warning_or_clipping(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``fgmc codebook show`` of a long non-Latin name: no warning, the title and legend inside the figure."""
    import json
    import warnings

    import fg_motioncomm.reporting.plots as plots

    d = paper_codebook().to_dict()
    d["name"] = "Ünïcödé кодовая книга with a very, very long name — for titles that would not fit in one line"
    d["classes"] = {f"класс-{k}-с-очень-длинным-именем": v for k, v in d["classes"].items()}
    src = tmp_path / "cb.json"
    src.write_text(json.dumps(d, ensure_ascii=False), encoding="utf-8")
    figures = []
    real_save = plots.save_figure
    monkeypatch.setattr(plots, "save_figure", lambda fig, path: (figures.append(fig), real_save(fig, path))[1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["codebook", "show", str(src), "--out", str(tmp_path / "cb.png")]) == 0
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = figures[0]
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    box = fig.bbox
    ax = fig.axes[0]
    for artist in (ax.title, ax.get_legend()):
        ext = artist.get_window_extent(renderer)
        assert box.x0 - 1 <= ext.x0 and ext.x1 <= box.x1 + 1 and ext.y1 <= box.y1 + 1, artist


def test_send_quiet_shows_its_progress(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """``fgmc send --quiet`` hides the step table but not how far the run is (issue 33, item 10)."""
    import fg_motioncomm.cli.progress as progress

    monkeypatch.setattr(progress, "SHOW_AFTER_S", 0.0)
    assert main(["send", "H", "--quiet", "--decoder", "paper", "--policy", "random", "--seed", "1"]) == 0
    captured = capsys.readouterr()
    bars = [line for line in captured.err.splitlines() if re.match(r"\[[#-]+\] \d+/\d+ steps", line)]
    assert bars and bars[-1].split()[1].split("/")[0] == bars[-1].split()[1].split("/")[1]  # it reaches the end
    assert "policy" in captured.out and "decoded text" in captured.out


def test_tables_md_explains_every_column_and_compare_names_its_units(tmp_path: Path) -> None:
    """Every column of the headline table is explained above it; ``fgmc compare``'s summary has no raw key names."""
    import json

    from fg_motioncomm.reporting.tables import comparison_table, headline_rows
    from fg_motioncomm.running.compare import compare_log
    from fg_motioncomm.running.simulate import simulate_episode

    out_dir = tmp_path / "run"
    argv = ["experiment", "--episodes", "2", "--steps", "2", "--policies", "random", "--decoder", "paper",
            "--workers", "1", "--out", str(out_dir)]  # fmt: skip
    assert main(argv) == 0
    summary = json.loads((out_dir / "summary.json").read_text())
    legend = (out_dir / "tables.md").read_text().split("|")[0].lower()
    for column in headline_rows(summary)[0][4:]:
        name = column.split(" (")[0].split(" / ")[0].lower().removeprefix("final ")  # "final": the last step
        assert name in legend, column
    log = simulate_episode(paper_codebook(), "wide", 4, np.random.default_rng(0))
    text = comparison_table([compare_log(log, ("ekf", "isam2"))])
    assert "final_" not in text and "final attitude error (deg)" in text and "final P(true class)" in text
