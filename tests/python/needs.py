"""Preconditions of a test: a missing one fails the test in CI and skips it, named, elsewhere.

CI (``CI=true``, which is how ``.ci/run`` runs) installs every backend, binary and package
that the suite uses, so a missing one there is a broken setup, not a reason to pass. On a
developer's machine a backend or package may truly be absent; the test then skips and says
which precondition it lacks.
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

import pytest

IN_CI = os.environ.get("CI", "").lower() in {"1", "true", "yes"}


def need(ok: bool, reason: str) -> None:
    """Fail (in CI) or skip (elsewhere) the calling test unless `ok`; `reason` names what is missing."""
    if ok:
        return
    if IN_CI:
        pytest.fail(f"precondition missing in CI: {reason}", pytrace=False)
    pytest.skip(reason)


def need_module(name: str) -> ModuleType:
    """Import `name`, or fail (in CI) / skip (elsewhere) when it is not installed."""
    try:
        return importlib.import_module(name)
    except ImportError as e:
        if IN_CI:
            pytest.fail(f"precondition missing in CI: {name} is not importable ({e})", pytrace=False)
        pytest.skip(f"{name} is not installed ({e})", allow_module_level=True)
        raise  # unreachable: pytest.skip raises
