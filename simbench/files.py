"""Atomic file writes: a reader (or a run that stops half-way) never sees half a file; and the signals
that stop a run, held while a set of files is written."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from simbench.errors import InputError


def make_folders(*folders: Path, key: str = "--out") -> None:
    """Each folder made if it is not there (parents too): an InputError naming the first that cannot be,
    so a run finds out before it computes anything."""
    for folder in folders:
        try:
            Path(folder).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(str(folder), key, f"expected a writable folder ({exc.strerror})") from None


def write_atomic(path: Path, data: str | bytes | Callable[[Path], object]) -> None:
    """Write `data` (text, bytes, or a function that writes the file it is given) to a temporary
    file beside `path` with the same suffix, then rename it over `path`. A write that fails (a full
    disk, a folder gone) leaves `path` as it was and is an InputError naming it."""
    path = Path(path)
    tmp = path.with_name(f"{path.stem}.tmp{path.suffix}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, bytes):
            tmp.write_bytes(data)
        elif isinstance(data, str):
            tmp.write_text(data)
        else:
            data(tmp)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(str(path), "", f"could not be written ({exc.strerror or exc}); the files written "
                         "before it are kept") from None


def write_json(path: Path, data: dict) -> None:
    write_atomic(path, json.dumps(data, indent=2))


class Stopped(KeyboardInterrupt):
    """Ctrl-C, SIGTERM or SIGHUP (a batch scheduler, `timeout`, a closed terminal): what was computed is
    kept and the files say `interrupted`."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


STOPPING_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_holding = 0  # uninterrupted() blocks open
_held: list[int] = []  # signals that came while one was open
# the stopping signal that came, kept: where the handler's exception lands in code that Python runs but
# ignores the exceptions of (an object's finalizer), the next stop_if_signalled raises it again
_signalled: list[int] = []


def stop_on_signal(signum: int, frame: object) -> None:
    """The handler of STOPPING_SIGNALS: raise Stopped, or inside uninterrupted() when it ends."""
    _signalled.append(signum)
    if _holding:
        _held.append(signum)
        return
    raise Stopped(signum)


def stop_if_signalled() -> None:
    """Raise Stopped for a stopping signal that came and did not stop the run (a long loop calls this
    once an iteration)."""
    if _signalled and not _holding:
        raise Stopped(_signalled[0])


def forget_signals() -> None:
    """Once a stop is reported: a later run in this process starts unsignalled."""
    _signalled.clear()
    _held.clear()


@contextmanager
def uninterrupted() -> Iterator[None]:
    """A stopping signal that lands in this block stops the run when the block ends, not inside it: one
    landing while a set of files is written (or a module they need is half imported, such as matplotlib
    for a plot) would leave the set mixed and the next write broken. Any thread may receive a signal,
    so it is held here rather than masked."""
    global _holding
    _holding += 1
    try:
        yield
    finally:
        _holding -= 1
        if not _holding and _held:
            raise Stopped(_held.pop())
