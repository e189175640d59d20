"""Load LLVM-bundling libraries before circumspect's renderer initialises a GL driver.

Mesa's EGL loads its GL driver (``swrast_dri.so`` on a CPU, the same Mesa library on GPUs)
with ``RTLD_GLOBAL``, and that driver links Mesa's ``libLLVM``. From then on Mesa's LLVM
symbols sit in the process's global symbol scope, which the dynamic linker searches first.
A library loaded afterwards that carries its own LLVM build and exports it without binding
it to itself resolves part of that LLVM against Mesa's and crashes with SIGSEGV. triton's
``libtriton.so`` is one: ``torch._dynamo`` imports it, and every ``torch.optim`` optimizer
imports ``torch._dynamo``. Vulkan's drivers (lavapipe) are opened ``RTLD_LOCAL`` and are
harmless; the renderer's automatic backend choice probes GL only where a hardware GL
adapter could exist or Vulkan has none.

The Rust core calls :func:`before_gl_driver` right before it initialises a GL driver. It
loads each such library that is installed and not yet loaded (``RTLD_LOCAL | RTLD_NOW``, so
its symbols bind to itself and stay out of the global scope); Python's later import of it
finds it already loaded. That costs nothing when the library is not installed, and a few
tens of milliseconds once per process when it is. Where a library is installed but its
binary cannot be found or loaded, importing it after the GL driver is loaded raises
:class:`~circumspect.errors.LoadOrderError` instead of crashing.

This module does not know about every LLVM user in the world: it covers the libraries named
in :data:`LLVM_BUNDLES`.
"""

from __future__ import annotations

import ctypes
import importlib.abc
import importlib.machinery
import importlib.util
import os
import sys
from collections.abc import Sequence
from types import ModuleType

from .errors import LoadOrderError

__all__ = ["LLVM_BUNDLES", "before_gl_driver", "gl_driver_loaded", "preloaded"]

#: Python package → path of its LLVM-bundling shared library inside the package directory.
LLVM_BUNDLES: dict[str, tuple[str, ...]] = {
    "triton": ("_C", "libtriton.so"),
}

_gl_driver_loaded = False
_preloaded: dict[str, str] = {}
_handles: list[ctypes.CDLL] = []  # keep the libraries loaded for the life of the process


def gl_driver_loaded() -> bool:
    """Whether a circumspect renderer has initialised a GL driver in this process."""
    return _gl_driver_loaded


def preloaded() -> dict[str, str]:
    """Package → library path of each library :func:`before_gl_driver` loaded."""
    return dict(_preloaded)


def _library_path(package: str, relative: tuple[str, ...]) -> str | None:
    """The bundled library's path, found without importing ``package``; None if not installed."""
    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    for location in spec.submodule_search_locations:
        path = os.path.join(location, *relative)
        if os.path.isfile(path):
            return path
    return ""  # installed, but the library is not where we expect it


class _ImportGuard(importlib.abc.MetaPathFinder):
    """Refuses to import packages whose LLVM library could not be loaded before the GL driver."""

    def __init__(self, packages: set[str]) -> None:
        self.packages = packages

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        top = fullname.partition(".")[0]
        if top in self.packages and top not in sys.modules:
            raise LoadOrderError(
                f"importing {top} now would crash this process: a circumspect renderer has loaded "
                f"Mesa's GL driver, whose LLVM clashes with the LLVM inside {top}, and {top}'s own "
                f"library could not be loaded before it. Import {top} (or torch._dynamo) before "
                "creating a circumspect Renderer or BatchEnv, or use backend='vulkan'.",
                name=top,
            )
        return None


def before_gl_driver() -> None:
    """Load every installed library of :data:`LLVM_BUNDLES` that is not loaded yet.

    Called by the Rust core right before it initialises a GL driver; safe to call again.
    """
    global _gl_driver_loaded
    unprotected = set()
    for package, relative in LLVM_BUNDLES.items():
        if package in sys.modules or package in _preloaded:
            continue
        path = _library_path(package, relative)
        if path is None:
            continue
        try:
            if not path:
                raise OSError(f"{os.path.join(*relative)} not found in the {package} package")
            _handles.append(ctypes.CDLL(path, mode=os.RTLD_LOCAL | os.RTLD_NOW))
            _preloaded[package] = path
        except OSError:
            unprotected.add(package)
    if unprotected and not any(isinstance(f, _ImportGuard) for f in sys.meta_path):
        sys.meta_path.insert(0, _ImportGuard(unprotected))
    _gl_driver_loaded = True
