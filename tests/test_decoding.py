"""End to end on a clearly separable codebook: simulate -> log file -> replay decodes the true class."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fg_motioncomm.formats.codebook import separable_codebook
from fg_motioncomm.formats.episode import load_episode, save_episode
from fg_motioncomm.running.replay import replay
from fg_motioncomm.running.simulate import simulate_episode


@pytest.mark.parametrize("seed", range(20))
def test_separable_codebook_is_decoded(seed: int, tmp_path: Path) -> None:
    cb = separable_codebook()
    true_class = cb.class_names[seed % cb.M]
    log = simulate_episode(cb, true_class, 30, np.random.default_rng(seed))
    path = tmp_path / "episode.json"
    save_episode(log, path)
    result = replay(path, estimator="ekf")
    final = result.beliefs[-1]
    assert final.weights[cb.index(true_class)] > 0.95
    assert cb.class_names[final.map_index] == true_class
    # the log on disk replays to the same beliefs as the log in memory
    direct = replay(log, estimator="ekf")
    np.testing.assert_array_equal(direct.beliefs[-1].log_weights, final.log_weights)
    assert load_episode(path).truth_class == true_class
