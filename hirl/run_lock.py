"""A run owns its output: ``discover``, ``compose``, ``demos``, ``sweep`` and ``run`` hold a lock in ``--out``
for as long as they write.

The lock is a file (``--out/.hirl.lock``; for ``hirl demos``, whose ``--out`` is a file, ``FILE.lock`` beside
it) holding the owner's pid, host and command, locked with ``flock``. The operating system releases an
``flock`` when its process ends, however it ends (SIGKILL included), so a lock is never left held by a process
that is gone: the next run takes it over and says whose it was. A second run into a folder whose owner is
alive is refused with one line naming the owner, before it reads or writes anything there; ``--resume`` and
``--force`` are refused the same way.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path

from hirl.errors import HirlError

LOCK_NAME = ".hirl.lock"


class RunLocked(HirlError):
    """Another live process owns the output folder."""


def lock_path(out: Path, *, is_file: bool = False) -> Path:
    """Where the lock of output ``out`` lives (``is_file``: ``out`` is a file, e.g. ``hirl demos --out``)."""
    return out.with_name(out.name + ".lock") if is_file else out / LOCK_NAME


def _owner(text: str) -> str:
    try:
        o = json.loads(text)
        return f"pid {o['pid']} on {o['host']} (`{o['command']}`, since {o['started']})"
    except (ValueError, KeyError, TypeError):
        return "an unknown process"


@contextlib.contextmanager
def owned(path: Path, command: str, *, say=None) -> Iterator[Path]:
    """Hold the lock file ``path`` (its folder is created) while the body runs; a :class:`RunLocked` naming the
    owner where another live process holds it. ``say``: where to write the note that a lock left by a process
    that is gone was taken over (default stderr)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            with os.fdopen(fd) as f:
                owner = _owner(f.read())
            raise RunLocked(f"{path.parent}: in use by {owner}; wait for it to finish, or write to another "
                            f"--out (remove {path} only if that process is gone)") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # an owner that just finished removed this file: lock the one there now
    try:
        left = os.read(fd, 4096).decode(errors="replace")
        if left.strip():
            (say or (lambda m: print(m, file=sys.stderr)))(
                f"note: {path.parent}: took over the lock of {_owner(left)}, which is no longer running")
        me = {"pid": os.getpid(), "host": socket.gethostname(), "command": command,
              "started": time.strftime("%Y-%m-%d %H:%M:%S")}
        os.lseek(fd, 0, os.SEEK_SET)
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(me).encode())
        os.fsync(fd)
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)  # still holding the flock: nobody else can be the owner of this file
        os.close(fd)
