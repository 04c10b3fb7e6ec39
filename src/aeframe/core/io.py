"""File I/O shared by every layer.

Atomic writing (a result is either completely on disk or not at all, and survives a power loss
once the call returns) and text reading that turns undecodable bytes and folders into named
:class:`~aeframe.core.errors.InputError` s instead of ``UnicodeDecodeError`` tracebacks."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .errors import InputError


def _fsync_path(path: Path, directory: bool = False) -> None:
    """Flush ``path`` (a file, or a folder's entries) to the disk; a no-op where unsupported."""
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    try:
        fd = os.open(path, flags)
    except OSError:          # pragma: no cover - e.g. folders cannot be opened on Windows
        return
    try:
        os.fsync(fd)
    except OSError:          # pragma: no cover - file systems without fsync (some FUSE mounts)
        pass
    finally:
        os.close(fd)


def atomic_write(path: str | Path, writer: Callable[[Path], object], *,
                 sync_folder: bool = True) -> Path:
    """Call ``writer(tmp_path)`` then rename onto ``path`` (same directory, so the rename is atomic).

    The temporary file is fsynced before the rename and the folder after it, so after a power
    loss ``path`` holds either the old or the new content, never a torn or empty file.
    ``sync_folder=False`` leaves the folder's fsync to a later atomic write into the same folder
    (its fsync makes both renames durable together)."""
    from .errors import InputError
    path = Path(path)
    if path.is_dir():
        raise InputError("is a folder, not a file", source=str(path), field="path",
                         fix="give the path of the file to write (in that folder)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:      # a file where a folder should be, no permission, read-only
        raise InputError(f"cannot write into '{path.parent}' ({exc.strerror or exc})",
                         source=str(path), field="path",
                         fix="give a path in a folder you can write to") from None
    os.close(fd)
    tmp_path = Path(tmp)
    # mkstemp creates 0600; give the result the permissions a plain open() would (0666 & ~umask)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)
    try:
        writer(tmp_path)
        _fsync_path(tmp_path)
        os.replace(tmp_path, path)
        if sync_folder:
            _fsync_path(path.parent, directory=True)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically; returns the path."""
    return atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


def atomic_write_bytes(path: str | Path, data: bytes, *, sync_folder: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path (``sync_folder``: see
    :func:`atomic_write`)."""
    return atomic_write(path, lambda p: p.write_bytes(data), sync_folder=sync_folder)


def read_text(path: str | Path, what: str = "file", fix: str | None = None,
              error: type[InputError] | None = None) -> str:
    """The UTF-8 text of ``path`` (without a byte-order mark); an :class:`InputError` (or the
    subclass ``error``) naming the file if it is missing, a folder, unreadable or not UTF-8
    (with the offset of the first bad byte)."""
    from .errors import InputError
    err = error or InputError  # the error class the caller wants
    p = Path(path)
    if p.is_dir():
        raise err(f"is a folder, not a {what}", source=str(p),
                         fix=fix or f"give the path of the {what} itself")
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise err(f"no such {what}", source=str(p), fix=fix or "check the path") from None
    except OSError as exc:
        raise err(f"cannot read the {what} ({exc.strerror or exc})", source=str(p),
                         fix=fix or "check the path and its permissions") from None
    try:
        return data.decode("utf-8-sig")     # a byte-order mark (spreadsheets, Notepad) dropped
    except UnicodeDecodeError as exc:
        raise err(f"is not UTF-8 text (undecodable byte 0x{data[exc.start]:02x} at offset "
                         f"{exc.start})", source=str(p),
                         fix="save the file as UTF-8 (e.g. iconv -f latin1 -t utf-8)") from None


def ensure_output_dir(path: str | Path, field: str = "--out") -> Path:
    """Create output folder ``path`` (and parents) now, before any work is done; an
    :class:`InputError` if it is a file, cannot be created or is not writable."""
    from .errors import InputError
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"'{p}' is a file, not a folder", field=field,
                         fix="give a folder for the outputs (it is created if missing)")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the output folder '{p}' ({exc.strerror or exc})",
                         field=field, fix="choose a folder you can write to") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise InputError(f"the output folder '{p}' is not writable", field=field,
                         fix="choose a folder you can write to") from None
    return p


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        if np.iscomplexobj(obj):
            return {"__complex__": True, "real": obj.real.tolist(), "imag": obj.imag.tolist()}
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, complex):
        return {"__complex__": True, "real": obj.real, "imag": obj.imag}
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    return obj


def json_bytes(obj: Any) -> bytes:
    """``obj`` as indented UTF-8 JSON (numpy arrays and scalars, complex numbers and non-finite
    floats converted to plain JSON values), as :func:`atomic_write_json` writes it."""
    return (json.dumps(_jsonable(obj), indent=2, sort_keys=False) + "\n").encode("utf-8")


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON atomically (numpy arrays and scalars, complex numbers and
    non-finite floats are converted to plain JSON values); returns the path."""
    return atomic_write_bytes(path, json_bytes(obj))
