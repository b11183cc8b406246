"""Atomic file output: write to a temporary file in the same folder, then rename over the target.

Also the one place JSON text is made (:func:`json_text`), for files and for ``--json`` output alike: it is
strict JSON, with ``null`` where a number is undefined, never ``NaN`` or ``Infinity``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

from hctrl_sumo.errors import OutputError


def _make_folder(folder: Path) -> None:
    """Create ``folder`` and its parents; a file in the way (or no permission) is an :class:`OutputError`."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        why = "a file is in the way" if isinstance(exc, (FileExistsError, NotADirectoryError)) else exc.strerror
        raise OutputError(f"{folder}: cannot create the folder ({why})") from None


def check_folder(out: str | os.PathLike[str]) -> Path:
    """``out`` as a path, refused with :class:`OutputError` when it, or a folder above it, is a file.

    Nothing is created: call it before long work whose results go to ``out``.
    """
    target = Path(out)
    for p in (target, *target.parents):
        if p.exists():
            if not p.is_dir():
                where = "" if p == target else f" {p}"
                raise OutputError(f"{target}:{where} is a file, not a folder")
            break
    return target


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", **kwargs: Any) -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path``; on success it replaces ``path``, on error it is removed.

    :param path: the final file.
    :param mode: ``"w"`` (text) or ``"wb"`` (binary).
    """
    target = Path(path)
    if target.is_dir():
        raise OutputError(f"{target}: is a folder, not a file")
    _make_folder(target.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; the result gets the usual permissions
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    with atomic_open(path, "w", encoding="utf-8") as fh:
        fh.write(text)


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

    On failure the staging folder is removed and ``out`` is left as it was (not created if it did not exist).
    """
    target = Path(out)
    if target.exists() and not target.is_dir():
        raise OutputError(f"{target}: is a file, not a folder")
    _make_folder(target.parent)
    stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".staging", dir=target.parent))
    try:
        yield stage
        _make_folder(target)
        for item in stage.iterdir():
            dest = target / item.name
            if dest.is_dir() and not dest.is_symlink():
                shutil.rmtree(dest)
            os.replace(item, dest)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
