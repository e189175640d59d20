"""CPU kernels that give the same numbers on any x86-64 CPU with AVX2, AMD or Intel.

torch picks its CPU kernels per machine: MKL (matrix products, and the vector maths behind
``exp``, ``sqrt`` and others) takes other code paths on AMD and Intel CPUs and per instruction
set, and ATen's and oneDNN's own kernels (element-wise ops, reductions, convolutions) use
AVX-512 where the CPU has it, which sums in another order. So the same seed trained other
weights on two VMs of one kind. :func:`pin` caps all three before torch loads, with the
libraries' documented switches: ``MKL_CBWR=COMPATIBLE`` (MKL's conditional numerical
reproducibility), ``ATEN_CPU_CAPABILITY=avx2`` and ``ONEDNN_MAX_CPU_ISA=AVX2``. MKL's
``sqrt`` stays CPU-dependent even then (it refines an approximate reciprocal square root,
whose bits differ between CPUs), so training uses Adam's fused kernel, which takes the exact
square root (``train.make_optimizer``). The package applies :func:`pin` when it is imported; a
variable the user has set stays as it is, and ``CIRCUMSPECT_NATIVE_KERNELS=1`` skips the
pins (faster matrix products, numbers that depend on the CPU). It does nothing once torch
is loaded (the libraries read the variables when they start), and it does not make a CPU's
numbers equal a GPU's, or one torch release's another's.
"""

from __future__ import annotations

import os
import sys

PINS = {"MKL_CBWR": "COMPATIBLE", "ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2"}
"""The variables :func:`pin` sets, and their values."""

OPT_OUT = "CIRCUMSPECT_NATIVE_KERNELS"
"""Set to 1 to keep torch's per-CPU kernels."""


def pin(environ: os._Environ[str] | dict[str, str] = os.environ) -> dict[str, str]:
    """Set :data:`PINS` in ``environ`` where unset, unless :data:`OPT_OUT` is 1 or torch is
    already loaded; returns what it set."""
    if environ.get(OPT_OUT, "") == "1" or "torch" in sys.modules:
        return {}
    added = {key: value for key, value in PINS.items() if key not in environ}
    environ.update(added)
    return added
