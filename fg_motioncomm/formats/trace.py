"""Estimator traces (``fgmc-trace/1``, ``fgmc-trace/2``): the belief an estimator held after every step of a log.

Step ``k`` of a trace is the belief after ``steps[k-1]`` of the episode log; ``k = 0`` is the
prior (or the belief right after initialisation). Each step records the class weights, their
entropy (nats, eq. 26), the most probable class and every hypothesis' mean and covariance
(eq. 23). Traces are the estimators' output for later comparison and plotting; reading one
back checks that it is internally consistent (weights sum to 1, entropy and MAP class agree
with the weights), so a tool never plots a corrupt file.

Readings of points the spec leaves open: the trace's steps are exactly ``k = 0, 1, ..., K`` in
order; ``map_class`` may be any class of maximal weight (ties allowed).

``fgmc-trace/2`` is written when some class of the belief has several mixture components (a
multi-modal or split start, ``docs/estimators.md``); a belief of one component per class is
always written as ``fgmc-trace/1``, byte for byte as before. Version 2 has every key of version 1
with the same meaning -- ``weights`` the class probabilities, and ``mean`` / ``cov`` per class the
moments of that class's mixture (its components moment-matched) -- plus, per step,
``components``: ``[{"class": name, "weight": w, "mean": [9], "cov": [9 x 9]}, ...]`` with the
component weights summing to 1 and each class's summing to its ``weights`` entry. Readers of
version 1 keys therefore read a version-2 trace the same way; :func:`trace_from_dict` reads
both and rebuilds the components of version 2.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from fg_motioncomm.belief import GaussianMixtureBelief, entropy_from_log_weights
from fg_motioncomm.errors import InputError
from fg_motioncomm.formats.jsonio import (
    atomic_text_file,
    check_format,
    check_keys,
    class_map,
    dumps_json,
    expect_list,
    expect_object,
    expect_str,
    finite_array,
    finite_number,
    join_list,
    load_validated,
    short_repr,
    write_json_atomic,
)

TRACE_FORMAT = "fgmc-trace/1"
#: The format of a trace whose beliefs have several components per class.
TRACE_FORMAT_COMPONENTS = "fgmc-trace/2"
#: The weights of a step must sum to 1 within this; a weight may lie outside [0, 1] by as much (a
#: probability computed as ``exp`` of a log-weight can exceed 1 by an ulp) and is then clipped.
WEIGHT_SUM_TOL = 1e-9
#: The recorded entropy must match the one of the recorded weights within this (nats).
ENTROPY_TOL = 1e-6
_STEP_KEYS = ("k", "weights", "entropy", "map_class", "mean", "cov")


@dataclass(frozen=True, eq=False)
class Trace:
    """A validated trace.

    Parameters
    ----------
    estimator : str
        Name of the estimator that produced it (``ekf``, ``isam2``).
    class_names : tuple of str
        Hypothesis order of the beliefs.
    beliefs : tuple of GaussianMixtureBelief
        ``beliefs[k]`` is the belief after ``k`` steps (``beliefs[0]``: the prior), ``belief.k == k``.
    decoder : dict or None
        The ``fgmc-decoder/1`` object of the decoder that made it (``None``: not recorded).
    """

    estimator: str
    class_names: tuple[str, ...]
    beliefs: tuple[GaussianMixtureBelief, ...]
    decoder: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The ``fgmc-trace/1`` object."""
        return trace_to_dict(self.estimator, self.class_names, self.beliefs, decoder=self.decoder)


def trace_to_dict(
    estimator: str,
    class_names: Sequence[str],
    beliefs: Sequence[GaussianMixtureBelief],
    *,
    decoder: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Build the ``fgmc-trace/1`` object of a run.

    Parameters
    ----------
    estimator : str
        Estimator name.
    class_names : sequence of str, length M
        Class names in the beliefs' hypothesis order.
    beliefs : sequence of GaussianMixtureBelief
        ``beliefs[k]`` after ``k`` steps, ``k = 0 .. K``; each with ``M`` hypotheses and ``k`` equal
        to its position.
    decoder : dict, optional
        The ``fgmc-decoder/1`` object that decoded, recorded after ``estimator``.

    Returns
    -------
    dict
        With ``steps[k] = {k, weights, entropy, map_class, mean, cov}``; weights and entropy are
        plain floats (nats), means lists of 9 numbers, covariances 9 x 9 nested lists.

    Raises
    ------
    ValueError
        A belief with the wrong number of hypotheses or a ``k`` out of sequence (a caller's bug).
    """
    names = [str(c) for c in class_names]
    steps = [trace_step(i, b, names) for i, b in enumerate(beliefs)]
    fmt = TRACE_FORMAT_COMPONENTS if any("components" in s for s in steps) else TRACE_FORMAT
    head: dict[str, Any] = {"format": fmt, "estimator": str(estimator)}
    if decoder is not None:
        head["decoder"] = decoder
    return {**head, "classes": names, "steps": steps}


def trace_step(i: int, belief: GaussianMixtureBelief, names: Sequence[str], components: bool = False) -> dict[str, Any]:
    """``steps[i]`` of a ``fgmc-trace/1`` object: the belief after ``i`` steps (see :func:`trace_to_dict`).

    ``components`` writes the ``fgmc-trace/2`` table of components even for one component per
    class (a message's symbols may change between one and several).

    Raises
    ------
    ValueError
        The belief has the wrong number of hypotheses or ``belief.k != i`` (a caller's bug).
    """
    if belief.n_classes != len(names):
        raise ValueError(
            f"trace: belief {i} has hypotheses of {belief.n_classes} classes, expected {len(names)} ({names})"
        )
    if belief.k != i:
        raise ValueError(f"trace: belief {i} has k = {belief.k}; beliefs must be given for k = 0, 1, ... in order")
    w = belief.weights
    if belief.one_per_class:
        mean, cov = belief.mean, belief.cov
    else:
        mean, cov = class_moments(belief)
    step = {
        "k": i,
        "weights": {c: float(w[m]) for m, c in enumerate(names)},
        "entropy": float(belief.entropy),
        "map_class": names[belief.map_index],
        "mean": {c: mean[m].tolist() for m, c in enumerate(names)},
        "cov": {c: cov[m].tolist() for m, c in enumerate(names)},
    }
    if components or not belief.one_per_class:
        cw = np.exp(belief.log_weights)
        step["components"] = [
            {
                "class": names[int(c)],
                "weight": float(cw[j]),
                "mean": belief.mean[j].tolist(),
                "cov": belief.cov[j].tolist(),
            }
            for j, c in enumerate(belief.classes)
        ]
    return step


def class_moments(belief: GaussianMixtureBelief) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``(M, 9)`` and covariance ``(M, 9, 9)`` of each class's mixture (its components moment-matched).

    A class without a component of positive weight gets zeros and the identity (its probability
    is 0, so nothing reads them).
    """
    M = belief.n_classes
    mean, cov = np.zeros((M, 9)), np.tile(np.eye(9), (M, 1, 1))
    cw = np.exp(belief.log_weights)
    for m in range(M):
        idx = belief.components_of(m)
        if idx.size == 0 or cw[idx].sum() <= 0.0:
            continue
        w = cw[idx] / cw[idx].sum()
        mu = w @ belief.mean[idx]
        d = belief.mean[idx] - mu
        mean[m] = mu
        cv = np.einsum("j,jab->ab", w, belief.cov[idx]) + np.einsum("j,ja,jb->ab", w, d, d)
        cov[m] = 0.5 * (cv + cv.T)
    return mean, cov


class TraceWriter:
    """Write a ``fgmc-trace/1`` file one belief at a time, so that memory stays flat on long runs.

    The file is the same, byte for byte, as :func:`save_trace` of the whole run writes, and it
    appears only when the writer is closed (atomically, like every output; an exception inside
    the ``with`` block leaves no file).

    Parameters
    ----------
    path : path or text stream
        The trace file, or an open text stream (``sys.stdout``) to write to directly.
    estimator : str
    class_names : sequence of str, length M
    components : bool, optional
        ``True``: always ``fgmc-trace/2``; ``None``: the first belief decides.
    decoder : dict, optional
        The ``fgmc-decoder/1`` object that decoded, recorded after ``estimator``.

    Examples
    --------
    >>> with TraceWriter("trace.json", "isam2", log.codebook.class_names) as trace:   # doctest: +SKIP
    ...     replay(log, on_step=trace.write, keep_beliefs=False)
    """

    def __init__(
        self,
        path: str | os.PathLike[str] | TextIO,
        estimator: str,
        class_names: Sequence[str],
        components: bool | None = None,
        decoder: dict[str, Any] | None = None,
    ) -> None:
        self.path = path if hasattr(path, "write") else Path(path)
        self.decoder = decoder
        #: ``True``: always ``fgmc-trace/2`` (a message log); ``None``: the first belief decides
        self.force_components = components
        self.estimator = str(estimator)
        self.names = [str(c) for c in class_names]
        self.steps = 0
        self.bytes_written = 0
        self._stack: contextlib.ExitStack | None = None
        self._fh: TextIO | None = None
        self._components = False

    def __enter__(self) -> TraceWriter:
        stack = contextlib.ExitStack()
        self._fh = self.path if hasattr(self.path, "write") else stack.enter_context(atomic_text_file(self.path))
        self._stack = stack
        return self

    def _head(self, fmt: str) -> None:
        head = '{\n  "format": ' + dumps_json(fmt, 2, 10) + ',\n  "estimator": '
        head += dumps_json(self.estimator, 2, 13)
        if self.decoder is not None:
            head += ',\n  "decoder": ' + dumps_json(self.decoder, 2, 11)
        head += ',\n  "classes": ' + dumps_json(self.names, 2, 11)
        self._write(head + ',\n  "steps": [\n')

    def _write(self, text: str) -> None:
        assert self._fh is not None, "TraceWriter: use it in a with block"
        self._fh.write(text)
        self.bytes_written += len(text.encode("utf-8"))

    def write(self, belief: GaussianMixtureBelief) -> None:
        """Append the belief after ``self.steps`` steps (``belief.k`` must equal it).

        The first belief fixes the format: ``fgmc-trace/1`` for one component per class,
        ``fgmc-trace/2`` otherwise (or always, with ``components=True``); every later belief
        must be of the same kind.
        """
        step = trace_step(self.steps, belief, self.names, bool(self.force_components))
        if self.steps == 0:
            self._components = "components" in step
            self._head(TRACE_FORMAT_COMPONENTS if self._components else TRACE_FORMAT)
        elif ("components" in step) != self._components:
            raise ValueError(f"trace: belief {self.steps} changes between one and several components per class")
        text = "    " + dumps_json(step, 4)
        self._write(text if self.steps == 0 else ",\n" + text)
        self.steps += 1

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: Any) -> bool:
        stack, self._stack = self._stack, None
        assert stack is not None
        if exc is None:
            if self.steps == 0:
                exc = ValueError("trace: no belief was written (a trace has at least the prior, k = 0)")
                stack.__exit__(type(exc), exc, None)
                raise exc
            self._write("\n  ]\n}\n")
        return bool(stack.__exit__(exc_type, exc, tb))


def estimated_trace_bytes(belief: GaussianMixtureBelief, class_names: Sequence[str], steps: int) -> int:
    """About how large (bytes) the ``fgmc-trace/1`` file of ``steps`` steps after ``belief`` will be.

    One step of the trace is rendered from ``belief`` with every number given all its digits (a
    prior's zeros and round numbers print short, later steps' do not); the header is added.
    Within a few per cent on the paper's scenario.
    """
    offset = math.pi * 1e-7
    typical = GaussianMixtureBelief.trusted(
        belief.mean + offset, belief.cov + offset, belief.log_weights.copy(), 0, belief.classes, belief.n_classes
    )
    names = [str(c) for c in class_names]
    one = len(dumps_json(trace_step(0, typical, names), 4).encode("utf-8")) + 2
    return 100 + len(dumps_json(names).encode("utf-8")) + one * (steps + 1)


def trace_from_dict(d: Any, field: str = "trace") -> Trace:
    """Validate a parsed ``fgmc-trace/1`` object and rebuild its beliefs.

    Checks the format tag, the class list (non-empty, unique), that steps run ``k = 0 .. K``, that
    every step has exactly the keys ``k, weights, entropy, map_class, mean, cov`` with one entry per
    class, weights finite in [0, 1] (within ``WEIGHT_SUM_TOL``, then clipped) summing to 1 within
    it, the entropy equal to the weights' within ``ENTROPY_TOL``, ``map_class`` of maximal weight,
    means of 9 and covariances of 9 x 9 finite numbers.

    Raises
    ------
    InputError
        One line naming the field, e.g. ``trace.steps[4].weights: sum to 0.9, not 1``.
    """
    d = expect_object(d, field)
    version2 = d.get("format") == TRACE_FORMAT_COMPONENTS
    check_format(d, field, TRACE_FORMAT_COMPONENTS if version2 else TRACE_FORMAT)
    check_keys(d, field, ("format", "estimator", "classes", "steps"), ("decoder",))
    estimator = expect_str(d["estimator"], f"{field}.estimator")
    decoder = expect_object(d["decoder"], f"{field}.decoder") if "decoder" in d else None
    raw_names = expect_list(d["classes"], f"{field}.classes", what="class names")
    if not raw_names:
        raise InputError(f"{field}.classes: expected at least one class, got []")
    for i, c in enumerate(raw_names):
        expect_str(c, f"{field}.classes[{i}]")
        if c in raw_names[:i]:
            raise InputError(f"{field}.classes[{i}]: class name {c!r} appears twice")
    names = tuple(raw_names)
    listing = f"classes are {join_list(names)}"
    steps = expect_list(d["steps"], f"{field}.steps", what="steps")
    if not steps:
        raise InputError(f"{field}.steps: expected at least the step k = 0 (the prior), got []")
    beliefs = []
    for i, step in enumerate(steps):
        sf = f"{field}.steps[{i}]"
        step = expect_object(step, sf)
        check_keys(step, sf, _STEP_KEYS + (("components",) if version2 else ()))
        if not isinstance(step["k"], int) or isinstance(step["k"], bool) or step["k"] != i:
            raise InputError(f"{sf}.k: expected {i} (steps run k = 0, 1, ... in order), got {short_repr(step['k'])}")
        wmap = class_map(step["weights"], f"{sf}.weights", names, listing)
        w = np.array([_probability(wmap[c], f"{sf}.weights.{c}") for c in names])
        if abs(float(np.sum(w)) - 1.0) > WEIGHT_SUM_TOL:
            raise InputError(f"{sf}.weights: sum to {float(np.sum(w))!r}, not 1 (within {WEIGHT_SUM_TOL:g})")
        with np.errstate(divide="ignore"):
            log_w = np.log(w)
        entropy = finite_number(step["entropy"], f"{sf}.entropy")
        expected = entropy_from_log_weights(log_w)
        if not math.isclose(entropy, expected, rel_tol=0.0, abs_tol=ENTROPY_TOL):
            raise InputError(f"{sf}.entropy: {entropy!r} does not match the weights' entropy {expected:.9g} nats")
        map_class = step["map_class"]
        if map_class not in names:
            raise InputError(f"{sf}.map_class: {short_repr(map_class)} is not one of the classes ({join_list(names)})")
        if w[names.index(map_class)] < np.max(w):
            best = names[int(np.argmax(w))]
            raise InputError(f"{sf}.map_class: {map_class!r} is not the most probable class ({best!r})")
        means = class_map(step["mean"], f"{sf}.mean", names, listing)
        covs = class_map(step["cov"], f"{sf}.cov", names, listing)
        mean = np.stack([finite_array(means[c], f"{sf}.mean.{c}", (9,)) for c in names])
        cov = np.stack([finite_array(covs[c], f"{sf}.cov.{c}", (9, 9)) for c in names])
        if version2:
            beliefs.append(_components_belief(step["components"], f"{sf}.components", names, w, i))
        else:
            beliefs.append(GaussianMixtureBelief.from_weights(mean, cov, w, k=i))
    return Trace(estimator=estimator, class_names=names, beliefs=tuple(beliefs), decoder=decoder)


def _probability(value: Any, field: str) -> float:
    """A recorded probability: finite, in [0, 1] within ``WEIGHT_SUM_TOL``, clipped to [0, 1]."""
    x = finite_number(value, field)
    if not -WEIGHT_SUM_TOL <= x <= 1.0 + WEIGHT_SUM_TOL:
        raise InputError(f"{field}: expected a probability in [0, 1], got {short_repr(value)}")
    return min(max(x, 0.0), 1.0)


def _components_belief(value: Any, field: str, names: tuple[str, ...], w: np.ndarray, k: int) -> GaussianMixtureBelief:
    """The belief of a ``fgmc-trace/2`` step's ``components`` (checked against the class weights ``w``)."""
    items = expect_list(value, field, what="components")
    if not items:
        raise InputError(f"{field}: expected at least one component, got []")
    classes, cw, mean, cov = [], [], [], []
    for j, item in enumerate(items):
        cf = f"{field}[{j}]"
        item = expect_object(item, cf)
        check_keys(item, cf, ("class", "weight", "mean", "cov"))
        if item["class"] not in names:
            raise InputError(f"{cf}.class: {short_repr(item['class'])} is not one of the classes ({join_list(names)})")
        classes.append(names.index(item["class"]))
        cw.append(_probability(item["weight"], f"{cf}.weight"))
        mean.append(finite_array(item["mean"], f"{cf}.mean", (9,)))
        cov.append(finite_array(item["cov"], f"{cf}.cov", (9, 9)))
    cw_arr, cls = np.array(cw), np.array(classes)
    for m, c in enumerate(names):
        total = float(cw_arr[cls == m].sum())
        if abs(total - w[m]) > WEIGHT_SUM_TOL:
            raise InputError(f"{field}: the weights of class {c!r}'s components sum to {total!r}, not {float(w[m])!r}")
    return GaussianMixtureBelief.from_weights(np.array(mean), np.array(cov), cw_arr, k, cls, len(names))


def save_trace(trace: Trace, path: str | os.PathLike[str]) -> None:
    """Write ``trace`` as a ``fgmc-trace/1`` file, atomically (parent directories created)."""
    write_json_atomic(path, trace.to_dict())


def load_trace(path: str | os.PathLike[str]) -> Trace:
    """Read and validate a ``fgmc-trace/1`` file.

    Raises
    ------
    InputError
        One line: ``<path>: <field>: <problem>``.
    """
    return load_validated(path, trace_from_dict)
