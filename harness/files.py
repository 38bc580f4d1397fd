"""Writing results: output folders checked before use, files written whole, failed writes named.

* :func:`output_folder` makes an output folder once the command's input has been checked, and
  makes sure this user can write into it (:class:`OutputError` otherwise, a bad input).
* :func:`write_atomic` writes a file under a temporary name in the same folder and renames it,
  so a file is either absent or complete: a full disk or a kill mid-write never leaves a cut
  one under the real name.
* :func:`write_failure` says whether an ``OSError`` is a failed write (a full disk, a quota, a
  file size limit, an I/O error) rather than a bad input, and :func:`describe_write_failure`
  words it, naming the file and saying the disk is full.
* :class:`FolderLock` lets one writer at a time use an output folder (a sweep): a second one is
  refused with one line naming the holder (pid, host, since when).
"""
from __future__ import annotations

import errno
import json
import os
import socket
import tempfile
import time
from pathlib import Path

#: errno values of a write that failed for want of space or of a device, not for a bad path.
WRITE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO)


class OutputError(ValueError):
    """An output folder that cannot be used (a file, not writable, locked by another writer)."""


def output_folder(path, option: str = "--out") -> Path:
    """``path`` as a folder this user can write (created if needed), or :class:`OutputError`."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{option} {path}: is a file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=p, prefix=".flexarm_write_test_"):
            pass
    except OSError as exc:
        if exc.errno in WRITE_ERRNOS:
            raise OSError(exc.errno, exc.strerror, str(p)) from None
        raise OutputError(f"{option} {path}: cannot write there ({exc.strerror or exc})") from None
    return p


def write_atomic(path, data) -> Path:
    """Write ``data`` (str or bytes) to ``path`` whole: into a temporary file beside it, flushed to
    the disk, then renamed over ``path``. On a failure the temporary file is removed, ``path`` is
    as it was, and the ``OSError`` names ``path``."""
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else bytes(data)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise OSError(exc.errno, exc.strerror, str(path)) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path, obj) -> Path:
    """:func:`write_atomic` of ``obj`` as indented JSON."""
    return write_atomic(path, json.dumps(obj, indent=2))


def write_failure(exc: BaseException) -> bool:
    """Whether ``exc`` is a write that failed for want of space or of a device (:data:`WRITE_ERRNOS`)."""
    return isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS


def describe_write_failure(exc: OSError) -> str:
    """One line: which file could not be written and why (``the disk is full`` for ENOSPC)."""
    where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
    reason = {errno.ENOSPC: "the disk is full", errno.EDQUOT: "the disk quota is used up",
              errno.EFBIG: "the file is larger than this file system allows",
              errno.EIO: "the device reported an I/O error"}.get(exc.errno, exc.strerror or str(exc))
    return f"cannot write{where}: {reason} ({exc.strerror or exc})"


class FolderLock:
    """An exclusive lock on an output folder, held while the process lives (``fcntl.flock`` on
    ``DIR/.flexarm.lock``; the kernel drops it when the process ends, so a killed writer leaves no
    stale lock). The lock file records the holder: ``{"pid", "host", "command", "since"}``."""

    NAME = ".flexarm.lock"

    def __init__(self, folder, command: str = "flexarm"):
        self.path = Path(folder) / self.NAME
        self.command = command
        self._fd = None

    def acquire(self) -> "FolderLock":
        import fcntl

        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = json.loads(os.read(fd, 4096).decode() or "{}")
            except (OSError, ValueError):
                holder = {}
            os.close(fd)
            since = holder.get("since")
            when = time.strftime(" since %Y-%m-%d %H:%M:%S UTC", time.gmtime(since)) if since else ""
            raise OutputError(f"{self.path.parent}: in use by another {holder.get('command', 'flexarm')} "
                              f"(pid {holder.get('pid', '?')} on {holder.get('host', '?')}{when}); wait for it "
                              "to end or give another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "command": self.command,
                                 "since": time.time()}).encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the file drops the lock
            self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
