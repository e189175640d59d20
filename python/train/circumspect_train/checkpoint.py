"""Checkpoints: model, optimizer, ε, counters, RNG states and the run's arguments, in one file.

Writes are atomic (temporary file, then ``os.replace``), so an interrupted run leaves the
previous checkpoint intact; a write that fails (a full disk, say) raises ``OSError`` saying so
and removes the partial file. A checkpoint that does not fit the model raises
:class:`CheckpointError` naming the first mismatching key, before any weight is touched.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
from pathlib import Path
from typing import Any

import torch
from torch import nn

from circumspect_train import numerics
from circumspect_train.model import ModelConfig, config_from_dict, config_to_dict

FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable, or does not fit the model it is loaded into."""


def save(
    path: Path,
    model: nn.Module,
    config: ModelConfig,
    optimizer: torch.optim.Optimizer | None,
    state: dict[str, Any],
    average: dict[str, Any] | None = None,
) -> None:
    """Write ``model`` (+ its config), ``optimizer``, the run ``state`` and the weight
    ``average`` (:meth:`averaging.WeightAverage.state`, or None) to ``path`` atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format_version": FORMAT_VERSION,
        "model_config": config_to_dict(config),
        "model": model.state_dict(),
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "state": state,
        "average": average,
    }
    tmp = path.with_name(path.name + ".tmp")
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as exc:  # torch reports a short write as RuntimeError
        tmp.unlink(missing_ok=True)
        free = shutil.disk_usage(path.parent).free
        kept = f"the previous checkpoint {path} is kept" if path.exists() else "no checkpoint was written yet"
        raise OSError(
            f"cannot write the checkpoint {tmp} ({free / 2**20:.1f} MiB free there; {exc}); {kept}. "
            "Free some space and run the same command with --resume."
        ) from exc


@functools.cache
def code_fingerprint() -> str:
    """What identifies the code that trains and renders, stored in every checkpoint's state
    (``"code"``): a sha256 over the sources of ``circumspect_train`` and of ``circumspect``'s
    Python package, the size and modification time of its compiled extension (hashing that
    one, 80 MB, would cost every training process a third of a second), and this process's
    values of the kernel switches of ``numerics.PINS`` (torch's own kernels compute other
    numbers). A rebuilt or reinstalled wheel, an edited source file, or a run with
    ``CIRCUMSPECT_NATIVE_KERNELS=1`` gives another fingerprint."""
    import circumspect
    import circumspect._core

    digest = hashlib.sha256()
    for package in (Path(__file__).parent, Path(circumspect.__file__).parent):
        for source in sorted(package.rglob("*.py")):
            digest.update(f"{package.name}/{source.relative_to(package)}\0".encode())
            digest.update(source.read_bytes())
    core = os.stat(circumspect._core.__file__)
    digest.update(f"_core\0{core.st_size}\0{core.st_mtime_ns}".encode())
    for key in sorted(numerics.PINS):
        digest.update(f"{key}\0{os.environ.get(key, '')}\0".encode())
    return digest.hexdigest()


def load(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by :func:`save`."""
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:  # torch raises many types for a corrupt file
        raise CheckpointError(f"cannot read checkpoint {path}: {exc}") from exc
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path} is not a circumspect_train checkpoint (format {FORMAT_VERSION})")
    return payload


def model_config_of(payload: dict[str, Any]) -> ModelConfig:
    """The :class:`ModelConfig` a checkpoint was trained with."""
    return config_from_dict(payload["model_config"])


def has_average(payload: dict[str, Any]) -> bool:
    """Whether the checkpoint holds a running average of the weights (``--ema-decay`` > 0)."""
    return payload.get("average") is not None


def weights_kind(payload: dict[str, Any], averaged: bool) -> str:
    """Which weights :func:`load_model_state` loads: ``"average"`` with ``averaged`` where the
    checkpoint has one (:func:`has_average`), else ``"last"`` (the last update's)."""
    return "average" if averaged and has_average(payload) else "last"


def load_model_state(model: nn.Module, payload: dict[str, Any], path: Path, averaged: bool = False) -> None:
    """Load the checkpoint's weights into ``model``: the last update's, or with ``averaged``
    their running average where the checkpoint has one (:func:`weights_kind`);
    :class:`CheckpointError` if they do not fit."""
    expected = model.state_dict()
    source = payload["average"] if weights_kind(payload, averaged) == "average" else payload
    given: dict[str, torch.Tensor] = source["model"]
    for key in expected:
        if key not in given:
            raise CheckpointError(f"checkpoint {path} does not fit the model: key {key!r} is missing")
        if tuple(given[key].shape) != tuple(expected[key].shape):
            raise CheckpointError(
                f"checkpoint {path} does not fit the model: key {key!r} has shape "
                f"{tuple(given[key].shape)}, the model expects {tuple(expected[key].shape)}"
            )
    for key in given:
        if key not in expected:
            raise CheckpointError(f"checkpoint {path} does not fit the model: unexpected key {key!r}")
    model.load_state_dict(given)


def load_optimizer_state(optimizer: torch.optim.Optimizer, payload: dict[str, Any], path: Path) -> None:
    """Load the checkpoint's optimizer state; :class:`CheckpointError` if it has none or it does not fit."""
    if payload.get("optimizer") is None:
        raise CheckpointError(f"checkpoint {path} holds no optimizer state to resume from")
    try:
        optimizer.load_state_dict(payload["optimizer"])
    except (ValueError, KeyError) as exc:
        raise CheckpointError(f"checkpoint {path}: optimizer state does not fit: {exc}") from exc
