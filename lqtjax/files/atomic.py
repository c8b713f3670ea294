"""Atomic output files: all of a run's files appear together, or none of them does.

:class:`AtomicFiles` stages every output in a hidden temporary folder inside the target folder
(``.lqtjax-XXXXXXXX.tmp/``) and renames the files into place only when the ``with`` block ends
without an exception; on an exception the temporary folder is removed and the old files are left
untouched, so a failure never leaves a mix of new and old files. Temporaries that a writer makes
for itself next to its file (:func:`lqtjax.paper.plotting.save` does) go with the folder.

Signals: inside :func:`exit_on_signals`, SIGINT and SIGTERM remove every staged temporary folder,
print one line and exit at once with 130 / 143 (``os._exit``). The handler does not raise an
exception: one raised from a signal handler can land in a garbage-collector callback of JAX and be
ignored (the run then goes on), and unwinding while XLA still computes in its threads can crash
the interpreter on exit, or hang it: the interpreter's exit waits for XLA's threads. A Python
signal handler only runs when the main thread is back in the interpreter, not while it waits
inside XLA, so a watchdog thread, woken through ``signal.set_wakeup_fd``, exits too. The renames
that publish the files, and the book-keeping, defer a signal until they are done, so a signal
never splits them.

Files are published with mode ``0o666 & ~umask`` (0644 under the usual umask 022), like ``open``,
not the 0600 of :func:`tempfile.mkstemp`.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import tempfile
import threading
from pathlib import Path

import numpy as np

_live: list[AtomicFiles] = []  # staged and not yet published or discarded
_critical = 0  # > 0 while _live or the files are changed: a signal waits for the end
_pending: tuple[int, str] | None = None  # (exit code, message) of a signal that waited
_lock = threading.RLock()  # held through a deferred block, and by a signal's exit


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
def _signals_deferred():
    global _critical
    with _lock:  # the watchdog thread's exit waits for the block's end
        _critical += 1
        try:
            yield
        finally:
            _critical -= 1
            if _critical == 0 and _pending is not None:
                _exit(*_pending)


def signals_deferred():
    """A block that SIGINT and SIGTERM wait for (under :func:`exit_on_signals`): a signal that
    comes inside it takes effect when the block ends. For book-keeping that must not be split,
    e.g. publishing a file and the manifest that lists it (:mod:`lqtjax.batch`)."""
    return _signals_deferred()


def _exit(code: int, message: str) -> None:
    global _critical, _pending
    _critical, _pending = _critical + 1, None  # a second signal now only waits for os._exit
    for files in list(_live):
        files._discard()
    with contextlib.suppress(OSError):  # on a terminal, off a progress bar's unfinished line
        os.write(2, (b"\n" if os.isatty(2) else b"") + message.encode() + b"\n")
    os._exit(code)


@contextlib.contextmanager
def exit_on_signals(prog: str):
    """For the block: SIGINT exits 130 and SIGTERM 143, with ``prog: interrupted|terminated``
    on stderr, after removing the temporaries of every unfinished :class:`AtomicFiles`.

    Off the main thread (where Python cannot install handlers) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    exits = {signal.SIGINT: (130, f"{prog}: interrupted"),
             signal.SIGTERM: (143, f"{prog}: terminated")}

    def handler(signum, frame):
        _on_signal(*exits[signum])

    previous = {signum: signal.signal(signum, handler) for signum in exits}
    # Python's C-level handler writes the signal number to the wakeup fd at once, also while
    # the main thread waits inside XLA and the handler above cannot run.
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    previous_fd = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    threading.Thread(target=_watchdog, args=(read_fd, exits), name="lqtjax-signals",
                     daemon=True).start()
    try:
        yield
    finally:
        signal.set_wakeup_fd(previous_fd)
        for signum, old in previous.items():
            signal.signal(signum, old)
        os.close(write_fd)  # the watchdog reads the end of the pipe and stops


def _on_signal(code: int, message: str) -> None:
    global _pending
    with _lock:  # the main thread's handler and the watchdog: the first one exits
        if _critical:
            _pending = (code, message)
        else:
            _exit(code, message)


def _watchdog(read_fd: int, exits: dict) -> None:
    """Exit on a signal number read from ``read_fd`` (the wakeup fd's pipe) until its end."""
    try:
        while data := os.read(read_fd, 1):
            if data[0] in exits:
                _on_signal(*exits[data[0]])
    finally:
        os.close(read_fd)


class AtomicFiles:
    """Stage several output files in ``folder`` and publish them together.

    >>> with AtomicFiles(out) as files:                    # doctest: +SKIP
    ...     np.savez(files.stage("a.npz"), x=x)
    ...     plot(..., path=files.stage("b.png"))

    ``stage(name)`` returns the path to write in place of ``folder / name`` (same name, in the
    temporary folder). ``folder`` is created on the first ``stage``; if it did not exist and the
    block fails, it is removed again (when empty).
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self._tmp: Path | None = None
        self._names: list[str] = []
        self._created: list[Path] = []  # folders made here, outermost first

    def stage(self, name: str) -> Path:
        if Path(name).name != name or name in self._names:
            raise ValueError(f"cannot stage {name!r}: a plain file name, once per AtomicFiles")
        with _signals_deferred():
            if self._tmp is None:
                self._make_folder()
                self._tmp = Path(tempfile.mkdtemp(prefix=".lqtjax-", suffix=".tmp",
                                                  dir=self.folder))
                _live.append(self)
            self._names.append(name)
        return self._tmp / name

    def _make_folder(self) -> None:
        missing, folder = [], self.folder
        while not folder.exists() and folder != folder.parent:
            missing.append(folder)
            folder = folder.parent
        for folder in reversed(missing):
            folder.mkdir()
            self._created.append(folder)

    def __enter__(self) -> AtomicFiles:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        with _signals_deferred():
            if exc_type is not None or self._tmp is None:
                self._discard()
                return
            try:
                mode = 0o666 & ~umask()
                for name in self._names:
                    os.chmod(self._tmp / name, mode)
                for name in self._names:
                    os.replace(self._tmp / name, self.folder / name)
            except BaseException:
                self._discard()
                raise
            self._created.clear()  # the folders now hold the outputs: keep them
            self._discard()

    def _discard(self) -> None:
        with _signals_deferred():
            if self._tmp is not None:
                shutil.rmtree(self._tmp, ignore_errors=True)
                self._tmp = None
            for folder in reversed(self._created):
                with contextlib.suppress(OSError):  # not empty (someone else wrote there)
                    folder.rmdir()
            self._created.clear()
            if self in _live:
                _live.remove(self)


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
