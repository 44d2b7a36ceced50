"""Replay a recorded fgmc-episode/1 log with both estimators and print how they saw it.

fgmc simulate --seed 4 --out episode.json
python examples/replay_recorded_log.py episode.json
"""

from __future__ import annotations

import argparse
import sys

import fg_motioncomm
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.episode import load_episode
from fg_motioncomm.formats.trace import save_trace, trace_from_dict


def main(path: str) -> None:
    log = load_episode(path)  # validated: a malformed file raises InputError naming the field
    for estimator in ("ekf", "isam2"):
        result = fg_motioncomm.replay(log, estimator=estimator)
        final = result.beliefs[-1]
        probs = ", ".join(f"{n} {p:.3f}" for n, p in zip(result.class_names, final.weights, strict=True))
        print(f"{estimator:>5}: after {log.K} steps {probs}; entropy {final.entropy:.3f} nats")
        save_trace(trace_from_dict(result.to_trace()), f"trace-{estimator}.json")
    if log.truth_class:
        print(f"true class: {log.truth_class}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__.split("\n\n", 1)[1])
    ap.add_argument("log", help="a fgmc-episode/1 log (JSON), e.g. from fgmc simulate --out")
    args = ap.parse_args()
    try:
        main(args.log)
    except (InputError, OSError) as err:  # a user's file: one line, no traceback
        sys.exit(f"replay_recorded_log: {str(err).splitlines()[0]}")
