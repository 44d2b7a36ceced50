"""How the package compiles its numba kernels, with an on-disk cache that cannot go stale.

numba's on-disk cache (``cache=True``) decides that a cached function is fresh by a stamp of the
file that *defines* it (numba 0.68: the file's sha256; older versions: its mtime and size) and
by the function's own bytecode. A kernel that calls a jitted function of another module carries
that function's machine code (and the values of the globals it read) in its own cache entry, so
an edit of the other module goes unnoticed: ``planners/_kernels.py`` and
``estimators/_smoother_kernels.py`` would keep running the old code of
``estimators/_ekf_kernels.py``.

:func:`kernel` is ``numba.njit`` with the package's options and numba's own cache, except that
the freshness stamp of every kernel's cache index is the sha256 of the sources of *all* kernel
modules (:data:`KERNEL_MODULES`, this module included). numba compares that stamp whenever it
opens an index: after an edit of any kernel module every kernel is recompiled once, and the old
cache files are overwritten in place. Cache folders are the ones numba would choose
(``__pycache__`` next to the module, ``NUMBA_CACHE_DIR``, or the user-wide cache).

A kernel may only be defined in a listed module (:func:`kernel` refuses others), and kernel
modules import only from each other, numpy, numba and ``math`` (``tests/test_kernels.py``), so
that every source a compiled kernel depends on is covered by the stamp.
"""

from __future__ import annotations

import hashlib
import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba
from numba.core.caching import CompileResultCacheImpl, FunctionCache
from numba.core.dispatcher import Dispatcher

_PACKAGE = Path(__file__).resolve().parent

#: The kernel modules, relative to the package folder; their sources make up the cache stamp.
KERNEL_MODULES = (
    "_jit.py",
    "estimators/_ekf_kernels.py",
    "estimators/_smoother_kernels.py",
    "estimators/_smc_kernels.py",
    "planners/_kernels.py",
)

#: Compiler options of every kernel: IEEE arithmetic (no fastmath, so results are reproducible
#: bit for bit and equal to the numpy references), and the GIL released.
OPTIONS = {"fastmath": False, "nogil": True}


def sources_digest(package: Path = _PACKAGE) -> str:
    """sha256 (hex) of the paths and contents of the :data:`KERNEL_MODULES` under ``package``."""
    h = hashlib.sha256()
    for rel in KERNEL_MODULES:
        h.update(rel.encode() + b"\0")
        h.update((package / rel).read_bytes() + b"\0")
    return h.hexdigest()


#: The stamp of this process's kernels: computed once, when the first kernel module is imported.
SOURCES_DIGEST = sources_digest()


class _StampedLocator:
    """The cache locator numba chose for a kernel, with :data:`SOURCES_DIGEST` added to its stamp."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner

    def get_source_stamp(self) -> tuple[Any, str]:
        """numba's stamp of the defining file and the digest of all kernel modules."""
        return self._inner.get_source_stamp(), SOURCES_DIGEST

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


class _KernelCacheImpl(CompileResultCacheImpl):
    def __init__(self, py_func: Callable) -> None:
        super().__init__(py_func)
        self._locator = _StampedLocator(self._locator)


class KernelCache(FunctionCache):
    """numba's per-function cache (``cache=True``) with the stamp of :class:`_StampedLocator`."""

    _impl_class = _KernelCacheImpl


def _check_kernel_module(py_func: Callable) -> None:
    path = Path(inspect.getfile(py_func)).resolve()
    if path not in {(_PACKAGE / rel).resolve() for rel in KERNEL_MODULES}:
        raise RuntimeError(
            f"kernel {py_func.__qualname__!r}: defined in {path}, which is not one of the kernel modules "
            f"{KERNEL_MODULES} of fg_motioncomm._jit (add it there, so that edits of it reach the cache stamp)"
        )


def kernel(py_func: Callable | None = None, *, inline: str = "never", cache: bool = True) -> Any:
    """Compile ``py_func`` with numba in nopython mode (decorator, with or without arguments).

    Parameters
    ----------
    py_func : callable
        A function of one of the :data:`KERNEL_MODULES`.
    inline : {"never", "always"}
        ``"always"``: numba inlines the function into its jitted callers (small named helpers).
    cache : bool
        Cache the machine code on disk (default), stamped with :data:`SOURCES_DIGEST`. ``False``
        for functions numba cannot cache (those that take a jitted function as an argument).

    Returns
    -------
    numba.core.dispatcher.Dispatcher
        (The plain function when numba's JIT is disabled, ``NUMBA_DISABLE_JIT=1``.)
    """

    def compile_(f: Callable) -> Any:
        _check_kernel_module(f)
        dispatcher = numba.njit(f, inline=inline, **OPTIONS)
        if cache and isinstance(dispatcher, Dispatcher):
            # What njit(cache=True) does (Dispatcher.enable_caching), with the stamped cache.
            dispatcher._cache = KernelCache(dispatcher.py_func)
        return dispatcher

    return compile_ if py_func is None else compile_(py_func)
