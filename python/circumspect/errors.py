"""The exceptions circumspect raises. Every one derives from :class:`CircumspectError`.

Config and input errors are also ``ValueError``s, dataset file errors ``OSError``s, and
failures of the machinery (graphics device, scene generation) ``RuntimeError``s, so that
code written against the standard exceptions keeps working.
"""

from __future__ import annotations

__all__ = [
    "CircumspectError",
    "ConfigError",
    "InvalidInputError",
    "ActionError",
    "EpisodeStateError",
    "InfeasibleError",
    "SceneGenerationError",
    "AdapterError",
    "RenderError",
    "DatasetError",
    "LoadOrderError",
]


class CircumspectError(Exception):
    """Root of every circumspect exception."""


class ConfigError(CircumspectError, ValueError):
    """A ``SceneConfig`` field (or env argument) has a value that cannot work; the message names it."""


class InvalidInputError(CircumspectError, ValueError):
    """An argument has the wrong dtype, shape, range, or holds NaN; the message names it."""


class ActionError(InvalidInputError):
    """Actions out of range, of the wrong shape or of the wrong dtype."""


class EpisodeStateError(CircumspectError, RuntimeError):
    """``step`` after the last frame of an episode, or before ``reset``."""


class InfeasibleError(CircumspectError, ValueError):
    """No complete assignment avoids the forbidden (+inf) pairs."""


class SceneGenerationError(CircumspectError, RuntimeError):
    """No valid settled scene was found within the attempt budget."""


class RenderError(CircumspectError, RuntimeError):
    """The graphics device failed while rendering."""


class AdapterError(RenderError):
    """No usable graphics adapter; the message says what to install."""


class DatasetError(CircumspectError, OSError):
    """A dataset file is missing, truncated, foreign, or does not match the request."""


class LoadOrderError(CircumspectError, ImportError):
    """Importing a library now would crash the process, because a GL driver that clashes
    with it was loaded first; the message says what to import earlier instead."""
