"""The compiled kernels' on-disk cache (:mod:`fg_motioncomm._jit`): an edit of any kernel module
reaches every kernel that depends on it, and nothing outside the kernel modules can be compiled in."""

from __future__ import annotations

import ast
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import pytest

import fg_motioncomm
from fg_motioncomm import _jit

PACKAGE = Path(fg_motioncomm.__file__).resolve().parent

# Runs in a fresh interpreter on a copy of the package: a smoother kernel that reads a constant of
# _ekf_kernels.py, and the planner's Algorithm 2 that calls _ekf_kernels.wrap_kernel.
PROBE = """
import json
import numpy as np
import fg_motioncomm
from fg_motioncomm.belief import GaussianMixtureBelief
from fg_motioncomm.estimators._smoother_kernels import condition_kernel
from fg_motioncomm.estimators.ekf import MultiHypothesisEKF
from fg_motioncomm.planners import BeliefMDP, _kernels

A = np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.25]])
Sigma = np.diag([0.3, 0.2, 0.1])
value = condition_kernel(A, np.array([0.2, -0.1]), Sigma, 0.0, np.empty(3), np.empty((3, 3)))[0]  # the log-density
W = np.array([[[4.0, 0.0, 0.0], [4.0, 0.5, 0.0], [4.0, 0.5, 0.5]],
              [[4.0, 0.0, 0.0], [4.0, -0.5, 0.0], [4.0, 0.0, 0.5]]])
mean = np.zeros((2, 9))
mean[:, 6:9] = W[:, 0]
belief = GaussianMixtureBelief(mean, np.stack([np.eye(9) * 0.01] * 2), np.log([0.5, 0.5]))
tr = BeliefMDP(MultiHypothesisEKF(W)).transition(belief, 0, 0.25, [0.1, -0.2])
hits = [sum(f.stats.cache_hits.values()) for f in (condition_kernel, _kernels.belief_step)]
print(json.dumps({"package": fg_motioncomm.__file__, "condition": value, "omega0": tr.belief.mean[:, 0].tolist(),
                  "hits": hits}))
"""

# Appended to the copy's _ekf_kernels.py: wrap_kernel now also adds 1 to every omega_x.
WRAP_EDIT = """

_wrap_kernel_before_edit = wrap_kernel


@kernel
def wrap_kernel(mean, cov):
    _wrap_kernel_before_edit(mean, cov)
    for m in range(mean.shape[0]):
        mean[m, 0] += 1.0
"""


def _probe(root: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env["PYTHONPATH"] = str(root)
    res = subprocess.run([sys.executable, "-c", PROBE], cwd=root, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert Path(out["package"]).resolve().is_relative_to(root.resolve())  # the copy was imported
    return out


@pytest.mark.slow
@pytest.mark.skipif(numba.config.DISABLE_JIT, reason="numba's JIT is disabled")
def test_an_edit_of_ekf_kernels_reaches_the_cached_dependent_kernels(tmp_path: Path) -> None:
    """Cache written, cache used, ``_ekf_kernels.py`` edited (a constant and a helper): the
    smoother's and the planner's kernels, which only *import* from it, recompile and change."""
    shutil.copytree(PACKAGE, tmp_path / "fg_motioncomm", ignore=shutil.ignore_patterns("__pycache__"))
    first = _probe(tmp_path)
    assert first["hits"] == [0, 0]
    cached = _probe(tmp_path)
    assert cached["hits"][0] > 0 and cached["hits"][1] > 0  # both kernels came from the disk cache
    assert cached["condition"] == first["condition"] and cached["omega0"] == first["omega0"]

    src = tmp_path / "fg_motioncomm" / "estimators" / "_ekf_kernels.py"
    text, n = re.subn(r"^LOG_2PI = (.*)$", r"LOG_2PI = \1 + 1.0", src.read_text(), flags=re.M)
    assert n == 1
    src.write_text(text + WRAP_EDIT)
    edited = _probe(tmp_path)
    assert edited["hits"] == [0, 0]  # recompiled, although their own modules did not change
    assert edited["condition"] == pytest.approx(first["condition"] - 1.0, abs=1e-12)  # -0.5 * 2 * (LOG_2PI + 1)
    assert edited["omega0"] == pytest.approx([w + 1.0 for w in first["omega0"]], abs=1e-12)
    again = _probe(tmp_path)
    assert again["hits"][0] > 0 and again["hits"][1] > 0
    assert again["condition"] == edited["condition"] and again["omega0"] == edited["omega0"]


def test_kernel_modules_import_only_kernel_modules() -> None:
    """Every source a compiled kernel depends on is in the cache stamp: kernel modules import no
    other module of the package (numpy, numba and the standard library are versioned separately)."""
    allowed = {"fg_motioncomm." + rel.removesuffix(".py").replace("/", ".") for rel in _jit.KERNEL_MODULES}
    for rel in _jit.KERNEL_MODULES:
        tree = ast.parse((PACKAGE / rel).read_text())
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
                assert node.level == 0, f"{rel}: relative import"
            for name in names:
                if name.split(".")[0] == "fg_motioncomm":
                    assert name in allowed, f"{rel} imports {name}, which is not a kernel module"


def test_numba_is_compiled_only_through_the_kernel_decorator() -> None:
    """No module outside the kernel modules calls numba's compilers, so none escapes the stamp."""
    pattern = re.compile(r"\bnumba\.(n?jit|vectorize|guvectorize|cfunc)\b|from numba import")
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE).as_posix()
        if rel == "_jit.py":
            continue
        assert not pattern.search(path.read_text()), f"{rel} calls numba's compiler; use fg_motioncomm._jit.kernel"


def test_kernel_refuses_functions_outside_the_kernel_modules() -> None:
    def f(x: float) -> float:
        return x

    with pytest.raises(RuntimeError, match="not one of the kernel modules"):
        _jit.kernel(f)


def test_stamp_covers_every_kernel_module() -> None:
    assert _jit.SOURCES_DIGEST == _jit.sources_digest()
    for rel in _jit.KERNEL_MODULES:
        assert (PACKAGE / rel).is_file()
    decorated = re.compile(r"^@kernel\b", re.M)
    found = {p.relative_to(PACKAGE).as_posix() for p in PACKAGE.rglob("*.py") if decorated.search(p.read_text())}
    assert found == set(_jit.KERNEL_MODULES) - {"_jit.py"}
