"""Seeded look-alike codebooks: one seed one instance, every instance decodable, each family as described."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fg_motioncomm.cli.main import main
from fg_motioncomm.codebooks.check import check_codebook
from fg_motioncomm.codebooks.lookalike import FAMILIES, W0, lookalike_codebook
from fg_motioncomm.errors import InputError
from fg_motioncomm.scenario import nominal_start

SEEDS = range(20)


def _bearings_deg(a: np.ndarray, b: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Angle (deg) between the rays from ``origin`` to the points ``a`` and ``b`` (N, 3)."""
    u, v = a - origin, b - origin
    cos = np.sum(u * v, axis=1) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


@pytest.mark.parametrize("family", FAMILIES)
def test_a_seed_is_an_instance_and_every_instance_passes_the_check(family: str) -> None:
    books = [lookalike_codebook(family, s) for s in SEEDS]
    again = lookalike_codebook(family, np.random.default_rng(0))
    np.testing.assert_array_equal(books[0].waypoints, again.waypoints)
    assert len({np.asarray(b.waypoints).tobytes() for b in books}) == len(books)  # every seed its own
    for b in books:
        check_codebook(b)  # raises on a codebook the model cannot decode
        W = np.asarray(b.waypoints)
        assert W.shape == (3, 6, 3) and np.all(W[:, 0] == W0)
        assert np.linalg.norm(W[1:] - W[0], axis=-1).max() > 0.1  # the copies are other trajectories


@pytest.mark.parametrize("family", ["affine", "projective"])
def test_the_planar_families_lie_in_the_plane_the_physics_world_flies(family: str) -> None:
    from fg_motioncomm.running.world import make_world

    for s in SEEDS:
        cb = lookalike_codebook(family, s)
        assert np.all(np.asarray(cb.waypoints)[..., 0] == 0.0)
    for m in range(cb.M):
        make_world("physics", cb, m)  # refuses a codebook it cannot fly


def test_the_depth_copies_look_like_the_base_from_the_start_but_are_not_it() -> None:
    """An image-preserving copy (every loop copy, the depth family's last) stays within 2.5 deg of the base's
    bearings from the nominal start while it lies at least 0.2 m off the plane: only parallax tells them apart."""
    for family, copies in (("loop", (1, 2)), ("depth", (2,))):
        for s in SEEDS:
            W = np.asarray(lookalike_codebook(family, s).waypoints)
            t = nominal_start(W)[3:]
            for c in copies:
                assert np.abs(W[c, :, 0]).max() >= 0.2
                assert _bearings_deg(W[0], W[c], t).max() < 2.5, (family, s, c)


def test_bad_arguments_are_refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for kwargs, message in (
        ({"family": "spiral"}, "family: unknown family 'spiral'"),
        ({"family": "affine", "classes": 1}, "classes: expected a whole number from 2 to 8, got 1"),
        ({"family": "affine", "waypoints": 3}, "waypoints: expected a whole number from 4 to 12, got 3"),
    ):
        family = kwargs.pop("family")
        with pytest.raises(InputError, match=message):
            lookalike_codebook(family, 0, **kwargs)
    out = tmp_path / "c.json"
    assert main(["codebook", "lookalike", "--classes", "9", "--out", str(out)]) == 2
    assert "--classes: expected a whole number from 2 to 8" in capsys.readouterr().err and not out.exists()


def test_the_command_writes_the_instance_of_its_seed(tmp_path: Path) -> None:
    out = tmp_path / "c.json"
    assert main(["codebook", "lookalike", "--family", "loop", "--seed", "4", "--classes", "4", "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["name"] == "lookalike-loop-4" and len(d["classes"]) == 4
    want = lookalike_codebook("loop", 4, classes=4)
    np.testing.assert_array_equal(np.array(list(d["classes"].values())), want.waypoints)


def test_the_cli_offers_every_family() -> None:
    from fg_motioncomm.cli.reference import command_parsers

    look = command_parsers()["codebook lookalike"]
    family = next(a for a in look._actions if a.dest == "family")
    assert tuple(family.choices) == FAMILIES


def _signed_area(points: np.ndarray) -> float:
    """Shoelace area of a loop in the (y, z) plane: its sign is the sense it runs round."""
    y, z = points[:, 1], points[:, 2]
    return 0.5 * float(np.sum(y * np.roll(z, -1) - np.roll(y, -1) * z))


def test_mirror_copies_run_the_other_way_round() -> None:
    """``mirror``: copy 1 (and every odd copy) runs round the other way, copy 2 the same way as the base."""
    for seed in SEEDS:
        W = np.asarray(lookalike_codebook("mirror", seed, classes=3).waypoints)
        base, odd, even = (_signed_area(W[m]) for m in range(3))
        assert base * odd < 0 < base * even
