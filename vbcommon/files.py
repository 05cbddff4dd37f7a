"""Files: atomic writes (a temporary file beside the target, then one rename, so a reader never sees
half a file and a failed write leaves the old one in place), and reading user files whose every
failure is one line (:class:`InputError`)."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename (parents made)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; match a plain open()
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """:func:`atomic_write_bytes` of ``text`` in UTF-8."""
    atomic_write_bytes(path, text.encode("utf-8"))


class InputError(ValueError):
    """A file that cannot be read as the text or JSON it should hold; the message is one line, without the
    path (the caller names the file and its option). ``missing`` is True when the file does not exist."""

    def __init__(self, message: str, missing: bool = False):
        super().__init__(message)
        self.missing = missing


def read_text_file(path: str | os.PathLike, kind: str = "JSON") -> str:
    """The UTF-8 text of ``path`` (a byte-order mark dropped); :class:`InputError` when it is missing,
    unreadable or not UTF-8 (``kind`` names what it should hold)."""
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise InputError("no such file", missing=True) from None
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror or exc}") from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"not UTF-8 text (expected {kind})") from None


def parse_json(text: str) -> Any:
    """``json.loads`` whose every failure is one :class:`InputError` line: bad syntax, and the two that
    ``json`` raises as other exceptions (an integer past Python's 4300-digit limit, nesting past the
    recursion limit)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON ({exc.msg}, line {exc.lineno})") from None
    except (ValueError, RecursionError):
        raise InputError("not usable JSON (a number too long or nesting too deep)") from None


def parse_toml(text: str) -> Any:
    """``tomllib.loads`` whose every failure is one :class:`InputError` line."""
    try:
        import tomllib
    except ImportError:  # Python 3.10: the same parser as the tomli package
        import tomli as tomllib

    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}") from None
    except (ValueError, RecursionError):  # an integer past 4300 digits, tables nested past the recursion limit
        raise InputError("not usable TOML (a number too long or nesting too deep)") from None


def read_json_file(path: str | os.PathLike) -> Any:
    """:func:`read_text_file` then :func:`parse_json`."""
    return parse_json(read_text_file(path, "JSON"))


def read_config_file(path: str | os.PathLike) -> Any:
    """A settings file: TOML when its name ends in ``.toml`` (any case), JSON otherwise."""
    if Path(path).suffix.lower() == ".toml":
        return parse_toml(read_text_file(path, "TOML"))
    return read_json_file(path)
