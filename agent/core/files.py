"""Result files written atomically: a temporary file in the same directory,
flushed and fsynced, then ``os.replace``d over the target. A reader sees the
old file or the whole new one, never a truncated one; a write that fails
(a full disk: ``ENOSPC``) leaves the old file as it was and no temporary.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

NO_SPACE = frozenset({errno.ENOSPC, errno.EDQUOT})


def no_space(exc: BaseException) -> bool:
    """True for the errors of a full disk (or a quota)."""
    return isinstance(exc, OSError) and exc.errno in NO_SPACE


MIN_FREE_FOR_RECORDING = 1 << 20
"""Bytes a recording needs free to start (Rerun's file sink blocks its caller
for good when the disk is full at open: seen with rerun-sdk 0.46, the lowest we
support; 0.47 raises "No space left" from ``set_sinks`` instead, probed on a full
tmpfs)."""


def require_free_space(
    path: str | os.PathLike[str], min_bytes: int = MIN_FREE_FOR_RECORDING
) -> None:
    """Raise ``OSError(ENOSPC)`` naming ``path`` when its file system has less than
    ``min_bytes`` free, so a recording that could not even start is refused at
    once (and said in one line) instead of hanging in the writer."""
    import errno
    import shutil

    d = Path(path)
    while not d.exists() and d != d.parent:
        d = d.parent
    free = shutil.disk_usage(d).free
    if free < min_bytes:
        raise OSError(errno.ENOSPC, f"{free} bytes free, a recording needs {min_bytes}", str(path))


def _umask() -> int:
    """This process's umask, without changing it (Linux: /proc; else set and restore)."""
    with contextlib.suppress(OSError, ValueError), open("/proc/self/status") as f:
        for line in f:
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _temp_for(target: Path) -> tuple[int, str]:
    """A temporary beside ``target`` with the mode a plain ``open`` would give
    (mkstemp makes it 0600: a result file others could read before)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    with contextlib.suppress(OSError):
        os.fchmod(fd, 0o666 & ~_umask())
    return fd, tmp


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str]) -> Iterator[IO[bytes]]:
    """A binary file object for ``path`` (for writers that want one: numpy,
    matplotlib); the target is replaced only if the block ends without error."""
    target = Path(path)
    fd, tmp = _temp_for(target)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(target.parent)


def write_atomic(path: str | os.PathLike[str], data: str | bytes) -> None:
    """Write ``data`` (text is UTF-8) to ``path`` atomically."""
    raw = data.encode() if isinstance(data, str) else data
    target = Path(path)
    fd, tmp = _temp_for(target)
    try:
        try:
            _write_all(fd, raw)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(target.parent)


def write_json(path: str | os.PathLike[str], obj: Any, indent: int | None = 2, **kw: Any) -> None:
    """``json.dumps(obj)`` to ``path`` atomically (encoded first: an object that
    does not serialise leaves the old file alone too)."""
    write_atomic(path, json.dumps(obj, indent=indent, **kw))


def _fsync_dir(d: Path) -> None:
    # the rename itself survives a crash only once the directory is synced
    with contextlib.suppress(OSError):
        fd = os.open(d, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
