"""Compare the EKF and the iSAM2 estimator on simulated logs (what `fgmc compare` does, as code).

python examples/compare_estimators.py --logs 10
"""

from __future__ import annotations

import argparse

import numpy as np

from fg_motioncomm.formats.codebook import load_codebook
from fg_motioncomm.reporting.tables import comparison_table
from fg_motioncomm.running.compare import compare_log
from fg_motioncomm.running.simulate import simulate_episode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--logs", type=int, default=10)
    ap.add_argument("--codebook", default="paper")
    args = ap.parse_args()
    cb = load_codebook(args.codebook)
    results = []
    for seed in range(args.logs):
        log = simulate_episode(cb, cb.class_names[seed % cb.M], 30, np.random.default_rng(seed))
        results.append(compare_log(log, ("ekf", "isam2"), name=f"seed {seed}"))
    print(comparison_table(results))


if __name__ == "__main__":
    main()
