"""Atomic output files: all of a run's files appear together, or none of them does.

:class:`AtomicFiles` stages every output in a hidden temporary file in the target folder
(``.NAME.XXXXXXXX.tmp``) and renames them into place only when the ``with`` block ends without
an exception. On any exception -- including ``KeyboardInterrupt`` and the exception the CLI's
SIGTERM handler raises -- the temporaries are removed and the old files are left untouched, so
a failure never leaves a mix of new and old files. SIGINT/SIGTERM are held back during the
renames and the clean-up, so a signal cannot split them.

Files are created with mode ``0o666 & ~umask`` (0644 under the usual umask 022), like ``open``,
not the 0600 of :func:`tempfile.mkstemp`.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import tempfile
from pathlib import Path

import numpy as np

_HELD_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def umask() -> int:
    """The process umask (read from /proc where possible, so it is never changed, not even
    briefly)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def signals_held():
    """Hold back SIGINT and SIGTERM (delivered when the block ends); a no-op where unsupported."""
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD_SIGNALS)
    except (AttributeError, OSError, ValueError):
        yield
        return
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class AtomicFiles:
    """Stage several output files in ``folder`` and publish them together.

    >>> with AtomicFiles(out) as files:                    # doctest: +SKIP
    ...     with open(files.stage("a.npz"), "wb") as f:
    ...         np.savez(f, x=x)
    ...     plot(..., path=files.stage("b.png"))

    ``stage(name)`` returns the path of a new empty temporary file to write (or replace) in
    place of ``folder / name``. ``folder`` is created on the first ``stage``; if it did not exist
    and the block fails, it is removed again (when empty).
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self._staged: dict[Path, Path] = {}  # final -> temporary
        self._created: list[Path] = []  # folders this object created, innermost last

    def stage(self, name) -> Path:
        final = self.folder / name
        if final in self._staged:
            raise ValueError(f"{final} is staged twice")
        self._make_folder()
        fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
        os.close(fd)
        self._staged[final] = Path(tmp)
        return Path(tmp)

    def _make_folder(self) -> None:
        missing = []
        folder = self.folder
        while not folder.exists() and folder != folder.parent:
            missing.append(folder)
            folder = folder.parent
        for folder in reversed(missing):
            folder.mkdir()
            self._created.append(folder)

    def __enter__(self) -> AtomicFiles:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            with signals_held():
                self._discard()
            return
        with signals_held():
            try:
                mode = 0o666 & ~umask()
                for tmp in self._staged.values():
                    os.chmod(tmp, mode)
                for final, tmp in self._staged.items():
                    os.replace(tmp, final)
            except BaseException:
                self._discard()
                raise
        self._staged.clear()

    def _discard(self) -> None:
        for tmp in self._staged.values():
            tmp.unlink(missing_ok=True)
        self._staged.clear()
        for folder in reversed(self._created):
            with contextlib.suppress(OSError):  # not empty (someone else wrote there): keep it
                folder.rmdir()
        self._created.clear()


def atomic_write(path, write, mode: str = "wb") -> Path:
    """Write ``path`` through ``write(file)`` into a temporary file, then rename it into place."""
    path = Path(path)
    with AtomicFiles(path.parent) as files:
        with open(files.stage(path.name), mode) as f:
            write(f)
    return path


def save_npz(path, **arrays) -> Path:
    """Write an ``.npz`` atomically; returns ``path``."""
    return atomic_write(path, lambda f: np.savez(f, **arrays))


def save_json(path, obj) -> Path:
    """Write ``obj`` as indented JSON atomically (NumPy scalars as floats); returns ``path``."""
    return atomic_write(path, lambda f: json.dump(obj, f, indent=2, default=float), mode="w")
