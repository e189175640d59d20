"""The same seed gives the same numbers on another CPU (``circumspect_train.numerics``).

The other CPU is an Intel Haswell emulated by ``qemu-x86_64`` (user mode, TCG) on whatever
this machine is: another vendor's code paths in MKL, another cache layout for oneDNN, and the
emulator's own answers for the instructions whose results are left to each CPU (approximate
reciprocals). Each run is a fresh interpreter, since the pins act before torch loads.
"""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from needs import need

from circumspect_train import numerics

PROBE = (
    "import os, circumspect_train, torch; x = torch.ones(64, 64); x @ x; "
    "print('capability', torch.backends.cpu.get_cpu_capability()); "
    "print('pins', *(os.environ.get(k, '-') for k in circumspect_train.numerics.PINS))"
)


def _unpinned_environ() -> dict[str, str]:
    """This process's environment without the pins and the opt-out, as a fresh shell has it."""
    return {k: v for k, v in os.environ.items() if k not in numerics.PINS and k != numerics.OPT_OUT}


def _probe(**env: str) -> str:
    env = _unpinned_environ() | {"MKL_VERBOSE": "1"} | env
    done = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_importing_the_package_pins_the_kernels_unless_the_user_set_them_or_opted_out() -> None:
    out = _probe()
    assert "CNR:COMPATIBLE" in out  # MKL's own report of its branch, on the product above
    assert "pins COMPATIBLE avx2 AVX2" in out
    assert "capability AVX512" not in out
    kept = _probe(MKL_CBWR="AUTO")
    assert "CNR:AUTO" in kept and "pins AUTO avx2 AVX2" in kept
    native = _probe(**{numerics.OPT_OUT: "1"})
    assert "CNR:OFF" in native and "pins - - -" in native


def test_pin_leaves_set_variables_and_does_nothing_once_torch_is_loaded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delitem(sys.modules, "torch")
    environ = {"MKL_CBWR": "AVX2"}
    assert numerics.pin(environ) == {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2"}
    assert environ["MKL_CBWR"] == "AVX2"
    assert numerics.pin({numerics.OPT_OUT: "1"}) == {}
    monkeypatch.setitem(sys.modules, "torch", torch)
    assert numerics.pin({}) == {}


def test_a_run_with_other_kernel_switches_has_another_code_fingerprint(monkeypatch: pytest.MonkeyPatch) -> None:
    """A run trained with torch's own kernels is not continued or kept as the pinned code's."""
    from circumspect_train import checkpoint

    fingerprint = checkpoint.code_fingerprint.__wrapped__  # the process's value is cached
    for key, value in numerics.PINS.items():
        monkeypatch.setenv(key, value)
    pinned = fingerprint()
    assert fingerprint() == pinned
    monkeypatch.delenv("MKL_CBWR")
    assert fingerprint() != pinned
    monkeypatch.setenv("MKL_CBWR", numerics.PINS["MKL_CBWR"])
    assert fingerprint() == pinned


def _train(run: str, runs: Path, emulate: str | None) -> dict[str, torch.Tensor]:
    cmd = [sys.executable, "-m", "circumspect_train.train", "--setup", "occluder", "--seed", "5", "--updates", "2"]
    cmd += ["--num-envs", "4", "--steps", "5", "--resolution", "32", "--threads", "1", "--no-progress"]
    cmd += ["--runs-dir", str(runs), "--run-name", run]
    if emulate:
        cmd = ["qemu-x86_64", "-cpu", emulate, *cmd]
    done = subprocess.run(cmd, env=_unpinned_environ(), capture_output=True, text=True, timeout=1200)
    assert done.returncode == 0, done.stderr[-3000:]
    return torch.load(runs / run / "checkpoint.pt", map_location="cpu", weights_only=False)["model"]


def test_a_seed_trains_the_same_weights_on_an_emulated_intel_cpu(tmp_path: Path) -> None:
    need(platform.machine() == "x86_64", "an x86-64 machine")
    need(shutil.which("qemu-x86_64") is not None, "qemu-x86_64 (Debian package qemu-user)")
    need(torch.backends.cpu.get_cpu_capability() != "DEFAULT", "a CPU with AVX2")
    here = _train("here", tmp_path, None)
    haswell = _train("haswell", tmp_path, "Haswell")
    assert here.keys() == haswell.keys()
    differ = [k for k in here if not torch.equal(here[k], haswell[k])]
    assert differ == [], f"{len(differ)} of {len(here)} tensors differ, e.g. {differ[:3]}"
