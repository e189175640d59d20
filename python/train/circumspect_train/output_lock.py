"""One writer per output directory: a training run directory or an evaluation's ``--out``.

:func:`exclusive` holds an OS advisory lock (``flock``) on ``DIR/.lock`` for as long as its
``with`` block runs. The OS releases it when the process ends, however it ends, so a
SIGKILLed run leaves nothing stale, and the next run (a ``--resume``, say) takes the lock
at once. A second writer fails straight away with :class:`OutputInUseError`, naming the
directory and the process that holds it. Readers (TensorBoard, a user's script, another
evaluation of the checkpoint) take no lock and are never stopped. It does not guard
against writers on other machines sharing the directory over NFS, where ``flock`` may be
local to each client.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

LOCK_FILE = ".lock"


class OutputInUseError(OSError):
    """Another process is writing to this output directory."""


@contextlib.contextmanager
def exclusive(directory: Path, what: str) -> Iterator[None]:
    """Hold the exclusive lock on `directory` (created if missing) while the block runs;
    `what` names the writer in the error (e.g. "training run")."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(os.fstat(fd).st_ino)
            by = f" (process {holder})" if holder is not None else ""
            raise OutputInUseError(
                f"{directory}: another {what}{by} is writing to this directory; wait for it to finish, "
                "or choose another directory"
            ) from None
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def _holder(inode: int) -> int | None:
    """The process holding a ``flock`` on the file with this inode, from ``/proc/locks``
    (Linux; None elsewhere or when it cannot be told)."""
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return None
    for line in lines:
        # "1: FLOCK  ADVISORY  WRITE 12345 08:01:1234567 0 EOF": pid, then major:minor:inode.
        fields = line.split()
        if len(fields) > 5 and fields[1] == "FLOCK" and fields[5].rsplit(":", 1)[-1] == str(inode):
            with contextlib.suppress(ValueError):
                return int(fields[4])
    return None
