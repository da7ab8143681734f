"""numba's on-disk cache (``cache=True``) of the compiled kernels.

numba keys a kernel's cache on its own source file only: a kernel that calls kernels of
another file (``inverse_kinematics_kernels.lm_solve`` the FK of ``kinematics_kernels``,
the stereo camera's kernels those of ``camera/optics.py``) keeps running what it was
compiled with after that file is edited. Tried with numba 0.68: a small callee (inlined) stays stale
whatever the order of the calls; a large one is resolved to whichever copy the process
loaded first. This test finds such caches before a wrong number does.
"""

from __future__ import annotations

import glob
import importlib
import inspect
import os
from pathlib import Path

from numba.core.registry import CPUDispatcher

import optiguide

PACKAGE = Path(optiguide.__file__).parent


def _kernel_modules():
    """The package's modules that compile kernels (their source says ``njit``)."""
    for path in sorted(PACKAGE.rglob("*.py")):
        if "njit" in path.read_text():
            relative = path.relative_to(PACKAGE.parent).with_suffix("")
            yield importlib.import_module(".".join(relative.parts))


def _callee_files(kernel, seen) -> set[str]:
    """Source files of the kernels ``kernel`` calls by name, directly or through others."""
    files = set()
    for name in kernel.py_func.__code__.co_names:
        callee = kernel.py_func.__globals__.get(name)
        if isinstance(callee, CPUDispatcher) and callee not in seen:
            seen.add(callee)
            files |= {inspect.getfile(callee.py_func)} | _callee_files(callee, seen)
    return files


def test_no_kernel_cache_is_older_than_the_kernels_it_calls():
    stale = []
    for module in _kernel_modules():
        source = inspect.getfile(module)
        for kernel in vars(module).values():
            if not (isinstance(kernel, CPUDispatcher) and inspect.getfile(kernel.py_func) == source):
                continue
            callees = _callee_files(kernel, set()) - {source}
            if not callees:
                continue
            newest_callee = max(os.path.getmtime(path) for path in callees)
            # numba's index of the kernel: <module>.<name>-<first line>.py<version>.nbi
            pattern = os.path.join(kernel.stats.cache_path, f"{Path(source).stem}.{kernel.py_func.__qualname__}-"
                                   f"{kernel.py_func.__code__.co_firstlineno}.py*.nbi")
            stale += [index for index in glob.glob(pattern) if os.path.getmtime(index) < newest_callee]
    assert not stale, (
        "numba cache written before a kernel it calls (in another file) was edited, so it may run "
        f"the old code. Remove these and run again: {stale}")
