"""Particle-filter reference for the class posterior of recorded logs, and how close the estimators come to it.

python examples/reference_posterior.py LOG_OR_FOLDER [...] [--particles 20000] [--runs 1] [--seed 0] [--save ref.npz]

For every class m a particle filter (N particles drawn from the class's prior) estimates the
evidence p(z_1:k | m) as the running product of the weighted mean incremental weights
(unbiased); the reference posterior is prior weight x evidence, normalised per step. Exact as N
grows: the model is the package's own (``transition``, ``observe``, ``sender_displacement``,
``initial_belief``), a detection of a sender behind the camera is scored with the camera's
clutter density, and a missing detection has likelihood 1.

Proposal: per particle an EKF-linearised optimal proposal (``observe_jacobian`` at g(s_i, u, m),
pixel noise inflated 1.5x), mixed 90/10 with the plain transition. The importance weights
p(z | s') N(s'; g, Q) / q(s') are exact, so the linearisation changes the variance, not the
target. Systematic resampling when ESS < N/2.

The reference is compared with the EKF, iSAM2 and iSAM2 (chart "pose3", relinearised) replayed
on the same logs, over steps 1..K. Run r on log i draws from ``numpy.random.default_rng([seed, i, r])``;
with ``--runs`` >= 2 the reference is the mean of the runs' posteriors and the run-to-run spread
is printed. About 8 s per log and run at 20000 particles (30 steps, 3 classes, one core).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from itertools import combinations
from pathlib import Path

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.errors import InputError, first_line
from fg_motioncomm.estimators.isam2 import ISAM2Settings
from fg_motioncomm.formats.episode import EpisodeLog, load_episode
from fg_motioncomm.models.camera import Camera
from fg_motioncomm.models.joint import observe, observe_jacobian, transition
from fg_motioncomm.models.sender import sender_displacement
from fg_motioncomm.running.compare import expand_log_paths
from fg_motioncomm.running.replay import initial_belief, replay

#: (label, estimator, iSAM2 settings) of the replayed estimators.
ESTIMATORS = (
    ("ekf", "ekf", None),
    ("isam2", "isam2", None),
    ("isam2 paper relinearised", "isam2", ISAM2Settings(relinearize=True)),
    ("isam2 pose3", "isam2", ISAM2Settings(chart="pose3")),
    ("isam2 pose3 relinearised", "isam2", ISAM2Settings(chart="pose3", relinearize=True)),
)
PRIOR_SHARE = 0.1  # share of particles proposed from the plain transition
R_INFLATION = 1.5  # proposal's pixel noise / R
MARGIN = 0.1  # reference top-two margin above which a step counts as resolved
LOG2PI = math.log(2.0 * math.pi)


def logsumexp(a: np.ndarray) -> float:
    """``log(sum(exp(a)))`` of a 1-d array, ``-inf`` if every entry is ``-inf``."""
    top = np.max(a)
    return float(top + np.log(np.sum(np.exp(a - top)))) if np.isfinite(top) else -math.inf


def gauss_log_norm(cov: np.ndarray) -> float:
    """Log normaliser ``-(n log 2 pi + log det cov) / 2`` of a Gaussian with covariance ``cov`` (n, n)."""
    return -0.5 * (cov.shape[0] * LOG2PI + np.linalg.slogdet(cov)[1])


def quad(d: np.ndarray, inv: np.ndarray) -> np.ndarray:
    """``d_i^T inv d_i`` per row of ``d`` (N, n); shape (N,)."""
    return np.sum((d @ inv) * d, axis=-1)


def inv_logdet_2x2(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse (N, 2, 2) and log-determinant (N,) of a stack of 2 x 2 matrices (much faster than ``np.linalg``)."""
    det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
    inv = np.stack([S[:, 1, 1], -S[:, 0, 1], -S[:, 1, 0], S[:, 0, 0]], axis=-1).reshape(-1, 2, 2) / det[:, None, None]
    return inv, np.log(det)


class Noise:
    """A log's noise model, factorised once: Q (9, 9), R (2, 2) and the proposal's pixel noise ``Rp = 1.5 R``."""

    def __init__(self, log: EpisodeLog) -> None:
        Q, R = np.asarray(log.Q, float), np.asarray(log.R, float)
        self.Q, self.LQ, self.Qinv, self.log_norm_q = Q, np.linalg.cholesky(Q), np.linalg.inv(Q), gauss_log_norm(Q)
        self.Rinv, self.log_norm_r = np.linalg.inv(R), gauss_log_norm(R)
        self.Rp = Rp = R_INFLATION * R
        self.LRp, self.Rpinv, self.logdet_rp = np.linalg.cholesky(Rp), np.linalg.inv(Rp), np.linalg.slogdet(Rp)[1]


def pixel_loglik(s: np.ndarray, z: np.ndarray, camera: Camera, noise: Noise) -> np.ndarray:
    """``log p(z | s)`` per particle ``s`` (N, 9): N(z; h(s), R) in front of the camera, clutter behind; (N,)."""
    zh, depth = observe(s, camera)
    with np.errstate(invalid="ignore", over="ignore"):
        ll = noise.log_norm_r - 0.5 * quad(z - zh, noise.Rinv)
    ll = np.where(depth > camera.min_depth, ll, camera.clutter_log_density())
    return np.where(np.isnan(ll), -np.inf, ll)


def propose(
    f: np.ndarray, w: np.ndarray, z: np.ndarray, camera: Camera, noise: Noise, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Draw ``s'`` from the defensive mixture proposal around the predictions ``f`` (N, 9).

    ``w`` (N, 9) is the transition noise already drawn. Returns ``s'`` (N, 9) and
    ``log N(s'; f, Q) - log q(s')`` (N,).
    """
    n = f.shape[0]
    zh, depth = observe(f, camera)
    ok = (depth > camera.min_depth) & np.all(np.isfinite(zh), axis=-1)  # where h can be linearised
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        G = observe_jacobian(f, camera)
    G = np.where(ok[:, None, None] & np.isfinite(G), G, 0.0)  # (N, 2, 9)
    GQ = G @ noise.Q
    S = GQ @ np.swapaxes(G, -1, -2) + noise.Rp  # innovation covariance (N, 2, 2)
    S_inv, logdet_S = inv_logdet_2x2(S)
    gain = np.swapaxes(GQ, -1, -2) @ S_inv  # Q G^T S^-1 (N, 9, 2)
    innov = np.where(ok[:, None], z - zh, 0.0)
    # Matheron's rule: s' = f + w + K (z - h(f) - G w - v) is a draw of N(mu, Sigma)
    v = rng.standard_normal((n, 2)) @ noise.LRp.T
    y = innov - np.einsum("nij,nj->ni", G, w) - v
    s_lin = f + w + np.einsum("nij,nj->ni", gain, y)
    from_prior = (rng.random(n) < PRIOR_SHARE) | ~ok
    s_new = np.where(from_prior[:, None], f + w, s_lin)

    log_trans = noise.log_norm_q - 0.5 * quad(s_new - f, noise.Qinv)
    # N(s'; mu, Sigma) with Sigma^-1 = Q^-1 + G^T Rp^-1 G and log det Sigma = log det Q + log det Rp - log det S
    dm = s_new - f - np.einsum("nij,nj->ni", gain, innov)
    Gd = np.einsum("nij,nj->ni", G, dm)
    log_norm = noise.log_norm_q - 0.5 * noise.logdet_rp + 0.5 * logdet_S
    log_lin = log_norm - 0.5 * (quad(dm, noise.Qinv) + quad(Gd, noise.Rpinv))
    mixture = np.logaddexp(math.log1p(-PRIOR_SHARE) + log_lin, math.log(PRIOR_SHARE) + log_trans)
    return s_new, log_trans - np.where(ok, mixture, log_trans)


def systematic_resample(log_w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Indices (N,) of a systematic resample of the normalised log-weights ``log_w`` (N,)."""
    c = np.cumsum(np.exp(log_w))
    c[-1] = 1.0
    return np.searchsorted(c, (rng.random() + np.arange(log_w.size)) / log_w.size, side="left")


def class_log_evidence(
    log: EpisodeLog, prior: GaussianMixtureBelief, m: int, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, float]:
    """``log p(z_1:k | class m)`` for k = 0..K, shape (K + 1,), and the smallest ESS / N before resampling."""
    noise, camera = Noise(log), log.camera
    waypoints = np.asarray(log.codebook.waypoints, float)
    s = rng.multivariate_normal(prior.mean[m], prior.cov[m], size=n, method="cholesky")
    log_w = np.full(n, -math.log(n))
    log_ev = np.zeros(log.K + 1)
    min_ess = 1.0
    for k, (u, z) in enumerate(zip(log.controls, log.observations, strict=True)):
        f = transition(s, u, sender_displacement(waypoints, k)[m])
        w = rng.standard_normal((n, 9)) @ noise.LQ.T
        if z is None:  # likelihood 1: move the particles, keep the weights
            s, log_ev[k + 1] = f + w, log_ev[k]
            min_ess = min(min_ess, 1.0 / np.sum(np.exp(2 * log_w)) / n)
            continue
        z = np.asarray(z, float)
        s, log_corr = propose(f, w, z, camera, noise, rng)
        a = log_w + pixel_loglik(s, z, camera, noise) + log_corr
        inc = logsumexp(a)
        if not np.isfinite(inc):
            raise RuntimeError(f"class {log.codebook.class_names[m]!r}: every particle has weight 0 at step {k}")
        log_ev[k + 1] = log_ev[k] + inc
        log_w = a - inc
        ess = 1.0 / np.sum(np.exp(2 * log_w))
        min_ess = min(min_ess, ess / n)
        if ess < 0.5 * n:
            s, log_w = s[systematic_resample(log_w, rng)], np.full(n, -math.log(n))
    return log_ev, min_ess


def reference_log_posterior(log: EpisodeLog, n: int, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """PF class log-posteriors per step, shape (K + 1, M), and the smallest ESS / N over the classes."""
    prior = initial_belief(log)
    per_class = [class_log_evidence(log, prior, m, n, rng) for m in range(log.codebook.M)]
    lp = np.asarray(prior.log_weights)[:, None] + np.array([ev for ev, _ in per_class])
    lp -= np.logaddexp.reduce(lp, axis=0)
    return lp.T, min(ess for _, ess in per_class)


def map_agreement(p: list[np.ndarray], q: list[np.ndarray]) -> tuple[np.ndarray, float]:
    """Per step of steps 1..K of all logs whether ``argmax p == argmax q`` (S,), and the share at the final steps."""
    same = np.concatenate([a[1:].argmax(-1) == b[1:].argmax(-1) for a, b in zip(p, q, strict=True)])
    return same, float(np.mean([a[-1].argmax() == b[-1].argmax() for a, b in zip(p, q, strict=True)]))


def max_abs_diff(p: list[np.ndarray], q: list[np.ndarray]) -> np.ndarray:
    """``max_m |p - q|`` per step of steps 1..K of all logs, shape (S,); ``p``, ``q`` per log (K + 1, M)."""
    return np.concatenate([np.abs(a[1:] - b[1:]).max(-1) for a, b in zip(p, q, strict=True)])


def estimator_row(ref: list[np.ndarray], est_log_w: list[np.ndarray]) -> dict[str, float]:
    """MAP agreement (all / resolved steps / final step), mean KL(ref || est) and mean max-abs weight difference.

    ``ref`` per log: reference probabilities (K + 1, M); ``est_log_w`` per log: log-weights (K + 1, M).
    """
    p = np.concatenate([r[1:] for r in ref])
    lq = np.concatenate([e[1:] for e in est_log_w])
    same, final = map_agreement(ref, est_log_w)
    top2 = np.sort(p, axis=-1)[:, -2:]
    resolved = top2[:, 1] - top2[:, 0] > MARGIN
    with np.errstate(divide="ignore", invalid="ignore"):
        kl = np.sum(np.where(p > 0, p * (np.log(p) - lq), 0.0), axis=-1)
    return {
        "map": float(same.mean()),
        "map_resolved": float(same[resolved].mean()) if resolved.any() else math.nan,
        "kl": float(kl.mean()),
        "dw": float(max_abs_diff(ref, [np.exp(e) for e in est_log_w]).mean()),
        "final": final,
    }


def print_stability(runs: list[list[np.ndarray]]) -> None:
    """Run-to-run spread of the PF posteriors (``runs[r][i]``: run r, log i, probabilities (K + 1, M))."""
    pairs = list(combinations(runs, 2))
    dw = np.concatenate([max_abs_diff(a, b) for a, b in pairs])
    same = np.concatenate([map_agreement(a, b)[0] for a, b in pairs])
    print(f"run-to-run stability ({len(runs)} runs, {len(pairs)} pairs, per step max_m |dw|):")
    print(f"  mean {dw.mean():.4f}, max {dw.max():.4f}, steps > 0.02: {np.mean(dw > 0.02):.1%}")
    print(f"  MAP agreement between runs: {same.mean():.1%}")


def print_table(ref: list[np.ndarray], estimates: dict[str, list[np.ndarray]]) -> None:
    """One row per estimator of :func:`estimator_row` against the reference."""
    print(f"MAP: share with the reference's MAP class over all steps, steps with reference top-two margin > {MARGIN:g}")
    print("and the final step of each log; KL and max|dw| (largest class-weight difference): means over steps")
    print(f"{'estimator':24} {'MAP all':>8} {'resolved':>9} {'KL(ref||est)':>13} {'max|dw|':>8} {'MAP final':>10}")
    for label, log_w in estimates.items():
        r = estimator_row(ref, log_w)
        res = "n/a" if math.isnan(r["map_resolved"]) else f"{r['map_resolved']:.1%}"
        print(f"{label:24s} {r['map']:8.1%} {res:>9s} {r['kl']:13.4f} {r['dw']:8.4f} {r['final']:10.2f}")


def save_reference(path: str, log_runs: list[list[np.ndarray]], paths: list[str]) -> None:
    """``logpost`` (runs, logs, K + 1, M) to ``path`` (NaN-padded where logs differ in K or M), with ``paths``."""
    k1, m = max(lp.shape[0] for lp in log_runs[0]), max(lp.shape[1] for lp in log_runs[0])
    out = np.full((len(log_runs), len(paths), k1, m), np.nan)
    for r, run in enumerate(log_runs):
        for i, lp in enumerate(run):
            out[r, i, : lp.shape[0], : lp.shape[1]] = lp
    with open(path, "wb") as fh:  # a file object: numpy would append ".npz" to a name without it
        np.savez(fh, logpost=out, paths=np.array(paths))


def reference_runs(paths: list[str], logs: list[EpisodeLog], n: int, seed: int, runs: int) -> list[list[np.ndarray]]:
    """PF log-posteriors ``[run][log]`` (K + 1, M); one progress line per log on stderr."""
    log_runs: list[list[np.ndarray]] = [[] for _ in range(runs)]
    for i, (path, log) in enumerate(zip(paths, logs, strict=True)):
        t0, min_ess = time.perf_counter(), 1.0
        for r in range(runs):
            lp, ess = reference_log_posterior(log, n, np.random.default_rng([seed, i, r]))
            log_runs[r].append(lp)
            min_ess = min(min_ess, ess)
        took = time.perf_counter() - t0
        print(f"[{i + 1}/{len(logs)}] {path}: {took:.1f} s, min ESS/N {min_ess:.4f}", file=sys.stderr, flush=True)
    return log_runs


def replay_estimators(logs: list[EpisodeLog]) -> dict[str, list[np.ndarray]]:
    """Per estimator label the class log-weights (K + 1, M) of every log."""
    return {
        label: [np.array([b.log_weights for b in replay(log, name, settings).beliefs]) for log in logs]
        for label, name, settings in ESTIMATORS
    }


def run(args: argparse.Namespace) -> None:
    """Load the logs, compute the reference, replay the estimators, print (and save)."""
    if args.save and Path(args.save).is_dir():
        raise InputError(f"--save: {args.save!r} is a folder, not a file name")
    if args.save and not Path(args.save).resolve().parent.is_dir():
        raise InputError(f"--save: folder {Path(args.save).resolve().parent} does not exist")
    paths = expand_log_paths(args.logs)
    logs = [load_episode(p) for p in paths]  # validate every file before the work
    for p, log in zip(paths, logs, strict=True):
        if log.K == 0:
            raise InputError(f"{p}: steps: the log has no steps")
    t0 = time.perf_counter()
    log_runs = reference_runs(paths, logs, args.particles, args.seed, args.runs)
    t1 = time.perf_counter()
    estimates = replay_estimators(logs)
    t2 = time.perf_counter()

    runs = [[np.exp(lp) for lp in run] for run in log_runs]
    ref = [np.mean([run[i] for run in runs], axis=0) for i in range(len(logs))]
    print(
        f"reference: particle filter, {args.particles} particles per class x {args.runs} run(s), seed {args.seed}; "
        f"{len(logs)} log(s), {sum(log.K for log in logs)} steps (PF {t1 - t0:.1f} s, replays {t2 - t1:.1f} s)"
    )
    if args.runs >= 2:
        print_stability(runs)
    print_table(ref, estimates)
    if args.save:
        save_reference(args.save, log_runs, paths)
        print(f"wrote {args.save}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("logs", nargs="+", help="fgmc-episode/1 logs, or folders searched for them")
    ap.add_argument("--particles", type=int, default=20000, help="particles per class (default 20000)")
    ap.add_argument("--seed", type=int, default=0, help="run r on log i uses default_rng([seed, i, r])")
    ap.add_argument("--runs", type=int, default=1, help="independent PF runs; >= 2 also prints their spread")
    ap.add_argument("--save", metavar="FILE.npz", help="write the reference log-posteriors of every run here")
    args = ap.parse_args(argv)
    if args.particles < 2 or args.runs < 1 or args.seed < 0:
        ap.error("expected --particles >= 2, --runs >= 1 and --seed >= 0")
    try:
        run(args)
    except InputError as err:
        print(f"reference_posterior.py: error: {err}", file=sys.stderr)
        return 2
    except RuntimeError as err:  # every particle of a class died, or an estimator failed
        print(f"reference_posterior.py: error: {first_line(err)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
