"""The example scripts run as documented (small settings) and print what they promise."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(script: str, *args: str, cwd: Path) -> str:
    out = subprocess.run(
        [sys.executable, str(EXAMPLES / script), *args], capture_output=True, text=True, cwd=cwd, timeout=600
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_own_codebook(tmp_path: Path) -> None:
    text = run("own_codebook.py", "--episodes", "3", cwd=tmp_path)
    assert (tmp_path / "my-codebook.json").exists() and (tmp_path / "my-codebook.png").exists()
    assert "decoded" in text and "of 3 episodes" in text


def test_replay_recorded_log(tmp_path: Path) -> None:
    from fg_motioncomm.cli.main import main

    assert main(["simulate", "--steps", "5", "--seed", "1", "--out", str(tmp_path / "ep.json")]) == 0
    text = run("replay_recorded_log.py", str(tmp_path / "ep.json"), cwd=tmp_path)
    assert text.count("after 5 steps") == 2
    assert (tmp_path / "trace-ekf.json").exists() and (tmp_path / "trace-isam2.json").exists()


@pytest.mark.parametrize(("script", "args", "needle"), [
    ("compare_estimators.py", ("--logs", "2"), "same MAP class"),
    ("decode_one_message.py", ("--seed", "1"), "sent: narrow"),  # the verdict line, graded by the truth
    # 'A' on a designed 4-class codebook, which both arms decode: the paired line over one seed
    ("coded_text_study.py", ("--world", "model", "--codebook", str(EXAMPLES / "codebooks" / "designed-C4-N5.json"),
                             "--text", "A", "--seeds", "1", "--workers", "1"),
     "coded: 1 of 1 right, 0 with a byte decided wrong"),
])  # fmt: skip
def test_other_examples(script: str, args: tuple[str, ...], needle: str, tmp_path: Path) -> None:
    assert needle in run(script, *args, cwd=tmp_path)


def test_reference_posterior(tmp_path: Path) -> None:
    from fg_motioncomm.cli.main import main

    log = tmp_path / "e.json"
    assert main(["simulate", "--codebook", "separable", "--steps", "8", "--seed", "1", "--out", str(log)]) == 0
    text = run("reference_posterior.py", str(log), "--particles", "1000", "--runs", "2", cwd=tmp_path)
    assert "run-to-run: MAP agreement 100.0% of steps" in text
    rows = {line[:26].strip(): line[26:].split() for line in text.splitlines() if line.startswith(("ekf", "isam2"))}
    assert len(rows) == 6 and "isam2 pose3 relin. lag 15" in rows
    assert float(rows["ekf"][0]) < 0.05  # mean KL(reference || EKF) on this easy log
    assert rows["ekf"][-1] == "100.0%"  # the EKF's MAP class is the reference's at every step


def test_reference_posterior_scores_class_weights_when_components_are_not_classes(tmp_path: Path) -> None:
    """A log whose default start has more components than classes: the estimators' rows are the
    KLs of their *class* weights (scored as component weights, the script had stopped on a
    shape error)."""
    from fg_motioncomm.cli.main import main
    from fg_motioncomm.formats.episode import load_episode
    from fg_motioncomm.running.replay import initial_belief

    log = tmp_path / "e.json"
    assert main(["simulate", "--codebook", "paper", "--steps", "3", "--seed", "0", "--out", str(log)]) == 0
    prior = initial_belief(load_episode(str(log)))
    assert prior.mean.shape[0] > prior.n_classes  # the case this test is about
    text = run("reference_posterior.py", str(log), "--particles", "300", "--runs", "2", cwd=tmp_path)
    kls = [float(line.split(" +- ")[0].split()[-1]) for line in text.splitlines() if line.startswith(("ekf", "isam2"))]
    assert len(kls) == 6
    assert all(0.0 <= kl < 10.0 for kl in kls)  # a KL in nats per step


def test_held_symbol_evidence(tmp_path: Path) -> None:
    """On the paper codebook in the model world one moving execution from a shared pose is below
    the 3.6 nats a decision needs against the closest class for every class, and one held
    execution is above it for every class (the proxy of docs/messages.md)."""
    text = run("held_symbol_evidence.py", "--codebook", "paper", cwd=tmp_path)

    def values(prefix: str) -> list[float]:
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(prefix))
        return [float(cell.split()[-1]) for cell in line.split("closest class:")[1].split(",")]

    moving, holding = values("moving"), values("holding")
    assert len(moving) == len(holding) == 3
    assert max(moving) < 3.6 < min(holding)


def test_lookalike_codebooks_are_valid_and_look_alike_from_the_front(tmp_path: Path) -> None:
    import numpy as np

    from fg_motioncomm.formats.codebook import load_codebook
    from fg_motioncomm.models import observe, paper_camera
    from fg_motioncomm.scenario import nominal_start

    text = run("lookalike_codebooks.py", "--out", str(tmp_path), cwd=tmp_path)
    assert text.count("wrote") == 2
    for name in ("hexagon-affine", "hexagon-depth"):
        cb = load_codebook(str(tmp_path / f"{name}.json"))
        shipped = load_codebook(str(EXAMPLES / "codebooks" / f"{name}.json"))
        np.testing.assert_array_equal(cb.waypoints, shipped.waypoints)  # the shipped files are the script's
        start = nominal_start(cb.waypoints)
        px = np.array([[observe(np.concatenate([start, w]), paper_camera())[0] for w in cls] for cls in cb.waypoints])
        gap = np.max(np.linalg.norm(px[:, None] - px[None], axis=-1))
        assert 5.0 < gap < 60.0  # distinct, but within tens of pixels of each other from the front
    deep = load_codebook(str(tmp_path / "hexagon-depth.json"))
    assert np.ptp(deep.waypoints[2, :, 0]) > 0.5  # the third class leaves the plane


def test_decoder_study_scores_replays(tmp_path: Path) -> None:
    from fg_motioncomm.cli.main import main

    for s in (1, 2):
        assert main(["simulate", "--steps", "6", "--seed", str(s), "--out", str(tmp_path / f"e{s}.json")]) == 0
    text = run(
        "decoder_study.py", str(tmp_path), "--configs", "ekf,isam2", "--json", str(tmp_path / "d.json"), cwd=tmp_path
    )
    assert "2 logs (0 left out" in text and text.count("\nekf ") == 1 and "isam2 " in text


def test_init_modes_study_pairs_its_arms(tmp_path: Path) -> None:
    text = run(
        "init_modes_study.py", "--episodes", "3", "--arms", "1:0,2:0", "--workers", "1", "--steps", "4", cwd=tmp_path
    )
    assert "3 paired episodes" in text and "modes 1 split 0" in text and "paired vs 1:0" in text


def test_robot_recording_goes_from_a_recording_to_an_exported_bag(tmp_path: Path) -> None:
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Reader

    text = run("robot_recording.py", "--out", str(tmp_path / "r"), cwd=tmp_path)
    assert "1. recorded" in text and "detections: 24 used, 24 ignored (outside the windows)" in text
    assert "plumb_bob distortion" in text and "sent: tilted" in text
    for name in ("episode.json", "trace.json"):
        assert (tmp_path / "r" / name).exists()
    with Reader(tmp_path / "r" / "exported") as reader:
        topics = {c.topic for c in reader.connections}
    assert {"/fgmc/class_probabilities", "/fgmc/hypotheses", "/fgmc/receiver_pose", "/sender/detection"} <= topics


def test_wrong_decisions_reports_each_deciding_log(tmp_path: Path) -> None:
    import json

    from fg_motioncomm.cli.main import main

    for s in (1, 2, 3):
        assert main(["simulate", "--steps", "20", "--seed", str(s), "--out", str(tmp_path / f"e{s}.json")]) == 0
    out = tmp_path / "rows.json"
    args = ("--particles", "300", "--workers", "1", "--json", str(out))
    text = run("wrong_decisions.py", str(tmp_path), *args, cwd=tmp_path)
    rows = json.loads(out.read_text())
    deciding = [r for r in rows if r["decision"] is not None]
    assert text.startswith(f"3 logs, {len(deciding)} decide, {sum(not r['right'] for r in deciding)} of them wrongly")
    for r in deciding:
        assert r["nees"] >= r["nees_pose"] >= 0.0 and r["att_std_deg"] > 0.0
        assert ("reference_p_true_at_decision" in r) == (not r["right"])


def test_physics_ablation_runs_its_variants(tmp_path: Path) -> None:
    text = run(
        "physics_ablation.py", "--variants", "base,no-clutter", "--episodes", "2", "--steps", "3", "--workers", "1",
        cwd=tmp_path,
    )  # fmt: skip
    lines = text.strip().splitlines()
    assert [line.split(":")[0] for line in lines] == ["base", "no-clutter"]
    assert all(" episodes, accuracy " in line and " decided, " in line for line in lines)


def test_hold_study_separates_the_walk_from_the_jitter(tmp_path: Path) -> None:
    import importlib.util

    import numpy as np

    spec = importlib.util.spec_from_file_location("hold_study", EXAMPLES / "hold_study.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    # synthetic views: yaw walks (4e-4 a period), roll jitters (3e-4 a capture), nothing else moves
    rng = np.random.default_rng(0)
    h, d = [], []
    for _ in range(4000):
        steps = rng.normal(0.0, 2e-2, size=6)  # yaw steps after views 0..5
        jit = rng.normal(0.0, np.sqrt(3e-4), size=7)  # roll at views 0..5 and at k = 0
        for j in range(6):
            h.append(6 - j)
            d.append([jit[j] - jit[6], 0, -steps[j:].sum(), 0, 0, 0])
    W, J = mod.fit_walk_jitter(np.array(h, float), np.array(d))
    np.testing.assert_allclose([W[2], J[0]], [4e-4, 3e-4], rtol=0.1)
    assert W[0] < 3e-5 and J[2] < 3e-5 and mod.round_up(6.13e-4) == 6.2e-4
    text = run("hold_study.py", "--episodes", "3", cwd=tmp_path)
    assert "walk W per period: roll" in text and "jitter J per capture: roll" in text


def test_mode_nees_study_level_is_uniform_for_a_truth_drawn_from_the_mixture() -> None:
    import importlib.util
    import math

    import numpy as np

    from fg_motioncomm.belief import GaussianMixtureBelief

    spec = importlib.util.spec_from_file_location("mode_nees_study", EXAMPLES / "mode_nees_study.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rng = np.random.default_rng(3)
    A = rng.standard_normal((2, 9, 9)) * 0.1
    cov = np.einsum("nij,nkj->nik", A, A) + 0.01 * np.eye(9)
    mean = np.zeros((2, 9))
    mean[1, 3] = 1.0  # two modes 1 m apart, one class
    b = GaussianMixtureBelief(mean, cov, np.log([0.7, 0.3]), classes=np.array([0, 0]), n_classes=1)
    levels, own_right = [], 0
    for _ in range(300):
        j = int(rng.random() < 0.3)
        truth = mean[j] + np.linalg.cholesky(cov[j]) @ rng.standard_normal(9)
        r = mod.score(truth, b, 0, rng, 500)
        levels.append(r["level"])
        own_right += r["own_rank"] == j  # mode 0 is the heaviest
    levels = np.array(levels)
    for a in (0.5, 0.9):  # uniform: 300 draws, 4 sd of a binomial share
        assert abs(np.mean(levels <= a) - a) < 4 * math.sqrt(a * (1 - a) / 300)
    assert own_right >= 290  # the modes are far apart: the truth's own mode is found
    # one Gaussian: the level is the chi2(9) cdf of the NEES; at NEES = 16.92 that is 0.95
    one = GaussianMixtureBelief(mean[:1], np.eye(9)[None], np.zeros(1))
    truth = np.zeros(9)
    truth[4] = math.sqrt(16.919)
    r = mod.score(truth, one, 0, rng, 20000)
    assert r["own_nees"] == pytest.approx(16.919)
    assert r["level"] == pytest.approx(0.95, abs=0.01)


def test_late_decisions_scores_every_decided_symbol_against_the_truth(tmp_path: Path) -> None:
    """At 1 % of the paper's noise every symbol is decided on time and rightly, and the sent class
    has a component consistent with the true pose at each symbol's end (a wrong truth step or
    state block in the NEES would put it far above the bound)."""
    import json

    from fg_motioncomm.formats.codebook import load_codebook
    from fg_motioncomm.formats.episode import save_episode
    from fg_motioncomm.running.message import run_message
    from fg_motioncomm.running.world import make_world
    from fg_motioncomm.scenario import paper_Q

    cb = load_codebook("paper")
    Q = paper_Q() * 0.01
    logs = tmp_path / "run" / "logs" / "model-stay-isam2"
    logs.mkdir(parents=True)
    for seed, msg in enumerate([(0, 2, 1), (2, 1, 0)]):
        w = make_world("model", cb, msg[0], Q=Q, message=msg, steps_per_symbol=cb.n)
        save_episode(run_message(cb, w, "stay", msg, seed=seed, Q=Q).log, logs / f"episode-{seed:04d}.json")
    out = tmp_path / "rows.json"
    text = run("late_decisions.py", str(tmp_path / "run"), "--workers", "1", "--json", str(out), cwd=tmp_path)
    rows = json.loads(out.read_text())
    assert len(rows) == 6 and all(r["right"] and not r["late"] for r in rows)
    assert all(0.0 <= r["nees_sent"] < 22.46 and r["nees_sent"] == r["nees_decided"] for r in rows)
    assert text.startswith("run: on time: 6 decisions, 0 wrong")


def result_row(policy: str, episode: int, weights: list, entropy: list, plan: list[float], **extra) -> dict:
    """A valid ``fgmc-result/1`` record of ``len(plan)`` steps (the script reads through ``read_results``)."""
    K = len(plan)
    return {"format": "fgmc-result/1", "policy": policy, "episode": episode, "estimator": "isam2", "world": "model",
            "seed": 0, "steps": K, "class": "a", "classes": ["a", "b"], "weights": weights, "entropy": entropy,
            "attitude_error_deg": [1.0] * (K + 1), "position_error": [0.1] * (K + 1), "plan_time_s": plan,
            "estimator_time_s": [0.001] * K, "observed": [True] * K, **extra}  # fmt: skip


def test_planner_arms_pairs_episodes(tmp_path: Path) -> None:
    """Hand-made rows: the arm ends 0.2 and 0.0 further from the truth than the reference (mean 0.1,
    standard error 0.1); an episode only the arm has (decided wrong) and a failed one are left out."""
    import json

    def row(policy: str, episode: int, p_true: float, plan: float) -> dict:
        return result_row(policy, episode, [[0.5, 0.5], [p_true, 1.0 - p_true]], [0.69, 0.1], [plan])

    rows = [row("mcts", 0, 0.9, 0.01), row("mcts", 1, 0.8, 0.01),
            row("greedy", 0, 0.7, 0.003), row("greedy", 1, 0.8, 0.005), row("greedy", 2, 0.01, 0.004)]  # fmt: skip
    rows.append(row("greedy", 3, 0.5, 0.004) | {"error": "failed"})
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    run_dir = tmp_path / "run"
    text = run("planner_arms.py", "--group", f"{run_dir}:mcts", f"{run_dir}:greedy", "--labels", "greedy", cwd=tmp_path)
    line = next(x for x in text.splitlines() if x.strip().startswith("greedy"))
    assert line.split()[1:5] == ["2", "0.250", "+0.100", "±"] and line.split()[5] == "0.100"
    assert "0/0" in line  # neither of its two common episodes crossed 0.95
    assert line.split()[-1] == "4.00"  # the median plan time (ms)


def test_planner_arms_counts_symbols(tmp_path: Path) -> None:
    """Message rows: the arm gets one more symbol right in episode 0 (+0.5 ± 0.5 per episode over two),
    and only planned steps (non-zero plan times) enter the planned time."""
    import json

    def row(policy: str, episode: int, decided: list, plan: list[float]) -> dict:
        symbols = [{"class": c, "decided": d, "posterior": [0.9, 0.1] if c == "a" else [0.1, 0.9]}
                   for c, d in zip(["a", "b"], decided, strict=True)]  # fmt: skip
        weights = [[0.5, 0.5], [0.9, 0.1], [0.9, 0.1]]
        return result_row(policy, episode, weights, [0.69, 0.3, 0.3], plan, symbols=symbols)

    rows = [row("mcts", 0, ["a", None], [0.0, 0.2]), row("mcts", 1, ["a", "a"], [0.0, 0.0]),
            row("greedy", 0, ["a", "b"], [0.004, 0.0]), row("greedy", 1, ["a", "a"], [0.0, 0.006])]  # fmt: skip
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    run_dir = tmp_path / "run"
    text = run("planner_arms.py", "--group", f"{run_dir}:mcts", f"{run_dir}:greedy", "--labels", "greedy", cwd=tmp_path)
    line = [x for x in text.splitlines() if x.strip().startswith("greedy")][-1].split()
    assert line[1:5] == ["3/4", "+0.500", "±", "0.500"]  # right: 3 of 4 against the reference's 2
    assert line[5:9] == ["1", "+0.000", "±", "0.000"]  # one wrong symbol in each arm
    assert line[-1] == "5.00"  # the median of the planned steps' 4 and 6 ms
