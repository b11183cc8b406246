"""Atomic file output: write to a temporary file in the same folder, then rename over the target.

Also the one place JSON text is made (:func:`json_text`), for files and for ``--json`` output alike: it is
strict JSON, with ``null`` where a number is undefined, never ``NaN`` or ``Infinity``.

A file or folder that cannot be written or read is an :class:`~hctrl_sumo.errors.OutputError` (or the reader's own
error class) naming the path and the system's reason (``no space left on device``, ``read-only file system``, ...):
:func:`check_folder` and :func:`check_file` find an unwritable output before long work starts (a probe write),
:func:`check_input` an input that exists but cannot be read; a write that fails half-way leaves the file as it was
(:func:`atomic_open`, :func:`append_whole`).
"""

from __future__ import annotations

import contextlib
import errno
import glob
import json
import math
import os
import shutil
import signal
import stat
import tempfile
import threading
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

from hctrl_sumo.errors import OutputError

WRITE_FAILURES = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO, errno.EROFS})
"""What writing into a file already open can fail with: the file system's fault, never the caller's code."""


def os_reason(exc: OSError) -> str:
    """The system's reason for ``exc``, in lower case (``no space left on device``, ``permission denied``)."""
    text = exc.strerror or str(exc) or type(exc).__name__
    return text[0].lower() + text[1:]


def unwritable(path: str | os.PathLike[str], exc: OSError) -> OutputError:
    """The :class:`OutputError` of ``path`` that could not be written because of ``exc``."""
    return OutputError(f"{path}: cannot be written ({os_reason(exc)})")


def make_folder(folder: str | os.PathLike[str]) -> Path:
    """Create ``folder`` and its parents; a file in the way, or a folder that cannot be made, is an
    :class:`OutputError` naming it and why."""
    path = Path(folder)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        why = "a file is in the way" if isinstance(exc, (FileExistsError, NotADirectoryError)) else os_reason(exc)
        raise OutputError(f"{path}: cannot create the folder ({why})") from None
    return path


def _existing_folder(target: Path) -> Path:
    """The nearest of ``target`` and the folders above it that exists; a file there is an :class:`OutputError`."""
    for p in (target, *target.parents):
        try:
            exists = p.exists()
        except OSError as exc:
            raise unwritable(target, exc) from None
        if exists:
            if not p.is_dir():
                where = "" if p == target else f" {p}"
                raise OutputError(f"{target}:{where} is a file, not a folder")
            return p
    return Path.cwd()


def _probe(folder: Path, target: Path) -> None:
    """Write a small file into ``folder`` and remove it: what the file system says is ``target``'s error."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".hctrl-probe.", dir=folder)
    except OSError as exc:
        raise unwritable(target, exc) from None
    try:
        os.write(fd, bytes(512))  # a block of data: an empty file fits on a full disk
        os.fsync(fd)
    except OSError as exc:
        raise unwritable(target, exc) from None
    finally:
        os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)


def check_folder(out: str | os.PathLike[str]) -> Path:
    """``out`` as a path, once results can be written there: call it before long work whose files go to ``out``.

    A file at ``out`` or above it, or a folder where a file cannot be written (a read-only file system, a full
    disk, no permission, a place where no file can be made), is an :class:`OutputError` naming ``out`` and the
    system's reason. A probe file is written into ``out``, or where it does not exist yet into the nearest folder
    above it, and removed: nothing is left, ``out`` is not created.
    """
    target = Path(out)
    _probe(_existing_folder(target), target)
    return target


def check_file(out: str | os.PathLike[str]) -> Path:
    """``out`` as a path, once a file can be written there (as :func:`check_folder`, for its folder); a folder at
    ``out`` is an :class:`OutputError`."""
    target = Path(out)
    if target.is_dir():
        raise OutputError(f"{target}: is a folder, not a file")
    _probe(_existing_folder(target.parent), target)
    return target


def check_input(path: str | os.PathLike[str], error: type[Exception], what: str = "file") -> Path:
    """``path`` as a path, once it is a regular file that can be read: else ``error`` naming it and why.

    A missing path is ``<path>: <what> not found``; a folder, a FIFO, a device or a socket is named as such (a FIFO
    is never opened: reading one waits for a writer); a file that cannot be opened or read gives the system's
    reason (``permission denied``, ``input/output error``).
    """
    p = Path(path)
    try:
        mode = p.stat().st_mode
    except FileNotFoundError:
        raise error(f"{p}: {what} not found") from None
    except OSError as exc:
        raise error(f"{p}: cannot be read ({os_reason(exc)})") from None
    if stat.S_ISDIR(mode):
        raise error(f"{p}: is a folder, not a {what}")
    if not stat.S_ISREG(mode):
        kind = "a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "a device"
        raise error(f"{p}: is {kind}, not a {what}")
    try:
        with p.open("rb") as fh:
            fh.read(1)
    except OSError as exc:
        raise error(f"{p}: cannot be read ({os_reason(exc)})") from None
    return p


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_STARTED = time.time()
"""When this process began writing: a staging file older than that is a killed run's, never one in flight here."""


def _drop_stale_staging(target: Path) -> None:
    """Remove what a killed run left of its atomic writes of ``target`` (``.NAME.*.tmp`` from before this process
    started), so a resumed run leaves the folder as an uninterrupted one does."""
    for stale in target.parent.glob(f".{glob.escape(target.name)}.*.tmp"):
        with contextlib.suppress(OSError):
            if stale.stat().st_mtime < _STARTED:
                stale.unlink()


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", **kwargs: Any) -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path``; on success it replaces ``path``, on error it is removed.

    A write that fails for the file system's reason (:data:`WRITE_FAILURES`, e.g. a full disk) is an
    :class:`OutputError` naming ``path``; ``path`` is left as it was.

    :param path: the final file.
    :param mode: ``"w"`` (text) or ``"wb"`` (binary).
    """
    target = Path(path)
    if target.is_dir():
        raise OutputError(f"{target}: is a folder, not a file")
    make_folder(target.parent)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise unwritable(target, exc) from None
    fh: IO[Any] | None = None
    try:
        try:
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; the result gets the usual permissions
            fh = os.fdopen(fd, mode, **kwargs)
        except OSError as exc:
            os.close(fd)
            raise unwritable(target, exc) from None
        try:
            yield fh
        except OSError as exc:
            if exc.errno in WRITE_FAILURES:
                raise unwritable(target, exc) from None
            raise
        try:
            fh.flush()
            os.fsync(fh.fileno())
            fh.close()
            os.replace(tmp, target)
        except OSError as exc:
            raise unwritable(target, exc) from None
        _drop_stale_staging(target)
    except BaseException:
        if fh is not None:
            with contextlib.suppress(OSError):  # what is still buffered cannot be written either
                fh.close()
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


_APPENDING = threading.Lock()


def append_whole(path: str | os.PathLike[str], data: bytes, sync: bool = True) -> None:
    """Append ``data`` to ``path`` whole or not at all: a write cut short (a full disk) is undone, the file
    keeps what it held, and the failure is an :class:`OutputError` naming ``path``.

    :param sync: on disk when this returns (``fsync``).
    """
    with _APPENDING:  # the length to go back to is only known while no one else appends
        try:
            fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        except OSError as exc:
            raise unwritable(path, exc) from None
        try:
            size = os.fstat(fd).st_size
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            if sync:
                os.fsync(fd)
        except OSError as exc:
            with contextlib.suppress(OSError):  # giving blocks back works on a full disk
                os.ftruncate(fd, size)
            raise unwritable(path, exc) from None
        finally:
            os.close(fd)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(text)


@contextlib.contextmanager
def interrupt_deferred() -> Iterator[None]:
    """Ctrl-C (SIGINT) inside the block takes effect when the block ends, as it would have at its start.

    Outside the main thread (where Python runs no signal handler) the block runs as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught:
            if callable(previous):
                previous(signal.SIGINT, None)  # Python's own handler raises KeyboardInterrupt here
            elif previous == signal.SIG_DFL:
                signal.raise_signal(signal.SIGINT)


def atomic_write_texts(files: Mapping[str | os.PathLike[str], str]) -> list[Path]:
    """Write each ``path: text`` atomically, as one set: a Ctrl-C while they are written waits until all are
    (a set of result files is never left with one of them new and another missing or old).

    :return: the paths, in the order given.
    """
    with interrupt_deferred():
        for path, text in files.items():
            atomic_write_text(path, text)
    return [Path(path) for path in files]


def _undefined_as_null(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {k: _undefined_as_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_undefined_as_null(v) for v in obj]
    return obj


def json_text(obj: Any, indent: int | None = None) -> str:
    """``obj`` as strict JSON text (RFC 8259): a NaN or infinite float, a value left undefined, becomes ``null``.

    ``allow_nan=False`` guards the result: a non-finite number that got past the conversion (a type that
    ``json`` turns into a float on its own) raises ``ValueError`` instead of writing ``NaN``.

    :param obj: dicts, lists, tuples, strings, numbers, booleans and ``None``.
    :param indent: as :func:`json.dumps` (``None``, the default: one line).
    """
    return json.dumps(_undefined_as_null(obj), indent=indent, allow_nan=False)


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented strict JSON (:func:`json_text`) to ``path`` atomically."""
    atomic_write_text(path, json_text(obj, indent=2) + "\n")


def atomic_copy(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
    """Copy ``src`` to ``dst`` atomically."""
    with open(src, "rb") as fin, atomic_open(dst, "wb") as fout:
        shutil.copyfileobj(fin, fout)


@contextlib.contextmanager
def staging_dir(out: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary folder beside ``out`` whose files are moved into ``out`` only if the block succeeds.

    On failure the staging folder is removed and ``out`` is left as it was (not created if it did not exist); a
    file that cannot be written in it is an :class:`OutputError` naming the file's place in ``out``.
    """
    target = Path(out)
    if target.exists() and not target.is_dir():
        raise OutputError(f"{target}: is a file, not a folder")
    make_folder(target.parent)
    try:
        stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".staging", dir=target.parent))
    except OSError as exc:
        raise unwritable(target, exc) from None
    try:
        try:
            yield stage
        except OutputError as exc:  # named by where it was going, not by the staging folder the user never sees
            raise OutputError(str(exc).replace(str(stage), str(target))) from None
        make_folder(target)
        try:
            for item in stage.iterdir():
                dest = target / item.name
                if dest.is_dir() and not dest.is_symlink():
                    shutil.rmtree(dest)
                os.replace(item, dest)
        except OSError as exc:
            raise unwritable(target, exc) from None
    finally:
        shutil.rmtree(stage, ignore_errors=True)
