"""Will this run compile the numba kernels first? (``fgmc`` announces the one-off pause.)

The compiled kernels (:mod:`fg_motioncomm.estimators._ekf_kernels`, ``_smoother_kernels``, ``_smc_kernels``,
:mod:`fg_motioncomm.planners._kernels`) are cached on disk by numba; the first run after an
install, or after a kernel's source changed, compiles them, which takes seconds.
:func:`kernels_to_compile` looks at numba's cache index of every cached kernel a run needs
(without compiling anything), so a command can say so before the pause instead of going quiet.
"""

from __future__ import annotations

import importlib

#: The kernel modules each part of a run calls.
KERNEL_MODULES: dict[str, tuple[str, ...]] = {
    "ekf": ("fg_motioncomm.estimators._ekf_kernels",),
    "isam2": ("fg_motioncomm.estimators._ekf_kernels", "fg_motioncomm.estimators._smoother_kernels"),
    "particles": ("fg_motioncomm.estimators._ekf_kernels", "fg_motioncomm.estimators._smc_kernels"),
    "planner": ("fg_motioncomm.estimators._ekf_kernels", "fg_motioncomm.planners._kernels"),
}
#: What a command prints before compiling (measured on the 2-core machine: 10-20 s for all kernels).
COMPILE_NOTICE = "compiling the numba kernels, once after an install (about 15 s)..."


def kernels_to_compile(*parts: str) -> list[str]:
    """The kernel modules of ``parts`` (keys of :data:`KERNEL_MODULES`) that a run will compile first.

    A module counts as compiled when numba has a fresh cache entry (an index of this numba
    version matching the source file's time stamp) for at least one of the kernels it defines:
    after an install, or an edit of the module, it has none. (A kernel only some settings call,
    compiled the first time they are used, is not announced.) Anything unexpected, such as
    changed numba internals, counts as compiled, so that a wrong guess never prints a notice.

    Returns
    -------
    list of str
        Module names, in the order of ``parts``; empty when everything is compiled already.
    """
    import numba

    dispatcher = getattr(getattr(numba, "core", None), "registry", None)
    dispatcher = getattr(dispatcher, "CPUDispatcher", None)
    if dispatcher is None:
        return []
    modules = list(dict.fromkeys(m for p in parts for m in KERNEL_MODULES[p]))
    out = []
    for name in modules:
        mod = importlib.import_module(name)
        fresh = []
        for obj in vars(mod).values():
            if not isinstance(obj, dispatcher) or getattr(obj.py_func, "__module__", None) != name:
                continue
            try:
                fresh.append(bool(obj._cache._cache_file._load_index()))  # a caching dispatcher's index
            except Exception:  # noqa: BLE001 - numba internals: never fail a run over a notice
                continue
        if fresh and not any(fresh):
            out.append(name)
    return out
