"""Writing files so that a kill, a crash or a second writer never leaves a half-written one.

Every file the library writes goes through :func:`atomic_write`: the bytes go to a temporary
file of a unique name beside the target, are flushed to disk, and the temporary file is renamed
over the target (``os.replace``, atomic on one file system). A reader sees the old file or the
new one, whole. The temporary names carry the host and process id, so a later write to the
same target removes the leftovers of writers that were killed (and only those).
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import socket
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

__all__ = ["atomic_write", "dir_lock", "file_mode", "remove_stale"]

_UMASK_LOCK = threading.Lock()


def _host() -> str:
    return re.sub(r"[^\w\-]", "_", socket.gethostname())[:40] or "host"


def _umask() -> int:
    """The process's umask, without changing it where the system says it (Linux)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:  # elsewhere: set and restore (the only portable way to read it)
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode ``open(path, "w")`` would give a new file: ``0o666`` less the umask."""
    return 0o666 & ~_umask()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # exists (another user's) or cannot tell: keep its file
    return True


def remove_stale(folder: Path, name: str | None = None) -> None:
    """Remove the temporary files in ``folder`` left by killed writers of this host (of the
    target ``name``, or of any target)."""
    target = re.escape(name) if name is not None else r".+"
    pat = re.compile(rf"\.{target}\.{re.escape(_host())}-(\d+)\.[^.]+\.tmp")
    try:
        names = os.listdir(folder)
    except OSError:
        return
    for entry in names:
        m = pat.fullmatch(entry)
        if m and int(m.group(1)) != os.getpid() and not _alive(int(m.group(1))):
            with contextlib.suppress(OSError):
                os.unlink(folder / entry)


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], None]) -> None:
    """Call ``write(f)`` on a new temporary file beside ``path``, flush it to disk and rename it
    over ``path`` (mode as ``open`` would give, i.e. honouring the umask). On any error the
    temporary file is removed and an ``OSError`` names ``path``, not the temporary file."""
    path = Path(path)
    folder = path.parent
    remove_stale(folder, path.name)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{_host()}-{os.getpid()}.", suffix=".tmp", dir=folder)
    except OSError as e:
        raise OSError(e.errno, f"cannot write {path}: {e.strerror}") from None
    try:
        with os.fdopen(fd, "wb") as f:
            os.chmod(tmp, file_mode())
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError):
            raise OSError(e.errno or errno.EIO, f"cannot write {path}: {e.strerror or e}") from None
        raise


@contextlib.contextmanager
def dir_lock(folder: Path) -> Iterator[None]:
    """An exclusive lock on ``folder`` between processes (``flock`` on a hidden lock file in
    it), held for the block; a no-op where ``fcntl`` does not exist."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    fd = os.open(folder / ".torch_constraints.lock", os.O_RDWR | os.O_CREAT, file_mode())
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock
