"""Output helpers shared by the commands: checked, atomic output folders and files, seed ranges, vine sources.

Every command writes through :func:`output_dir` (a folder) or :func:`output_file` (one file):

- the path is checked before any work: a missing parent that cannot be made, a parent
  that is a file, a folder without write permission, a file where a folder is wanted
  (or the reverse), the current folder itself: each is one :class:`UsageError` line;
- an existing, non-empty folder that vinebench did not write (no :data:`MARKER` file)
  is refused and left untouched, unless the command was given ``--force``;
- the output is built under a temporary name beside the target and renamed onto it
  at the end; an exception, Ctrl-C or SIGTERM (see :func:`vinebench.cli.main`) removes
  the temporary path, so a failed run leaves nothing half-written.

A folder written this way holds :data:`MARKER`, a small JSON file naming the command
(``{"format": "vinebench.output/1", "command": "prune", ...}``); such a folder may be
replaced by a later run without ``--force``.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator

from sim.spec_limits import MAX_SEED
from vbcommon.files import atomic_write_text
from vinebench.errors import UsageError

#: The file that marks a folder as vinebench's output (replaceable without ``--force``).
MARKER = ".vinebench"
MARKER_FORMAT = "vinebench.output/1"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _why(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


#: Errors of writing itself, wherever the file: a full disk or quota, a read-only file system.
_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS})


def _writing_error(exc: OSError, tmp: Path) -> bool:
    """Whether ``exc`` came from writing the output (a file under ``tmp``, or a full or read-only disk),
    not from something the command read (a missing input keeps its own message)."""
    inside = exc.filename is not None and Path(str(exc.filename)).is_relative_to(tmp)
    return inside or exc.errno in _WRITE_ERRNOS


def os_error_line(exc: OSError, option: str = "--out", tmp: Path | None = None, out: Path | None = None) -> str:
    """One line for an OSError raised while writing an output (permission, full disk, busy, ...); a file
    under the temporary ``tmp`` is named by where it was to go, under ``out``."""
    where = exc.filename if exc.filename is not None else "the output"
    if tmp is not None and out is not None and Path(str(where)).is_relative_to(tmp):
        where = out / Path(str(where)).relative_to(tmp)
    return f"{option} {where}: cannot write: {_why(exc).lower()}"


def _first_existing(path: Path) -> Path:
    p = path
    while not p.exists() and not p.is_symlink() and p != p.parent:
        p = p.parent
    return p


def _check_parent(path: Path, option: str) -> None:
    """The parent of ``path`` exists as a writable folder, or can be made (its nearest existing
    ancestor is a writable folder). Writability is tried, not inferred from permission bits: root
    passes every ``os.access`` test, yet cannot write in ``/proc`` or on a read-only mount."""
    parent = path.parent
    base = _first_existing(parent)
    if not base.is_dir():
        raise UsageError(f"{option} {path}: {base} is a file, not a folder")
    verb = "write in" if base == parent else "create folders in"
    try:
        probe = tempfile.mkdtemp(prefix=".vinebench-probe-", dir=base)
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot {verb} {base} ({_why(exc).lower()})") from None
    os.rmdir(probe)


def _refuse_special(out: Path, option: str) -> None:
    """The current folder, one of its ancestors and the filesystem root cannot be replaced."""
    resolved = out.resolve()
    cwd = Path.cwd().resolve()
    if resolved == cwd or resolved in cwd.parents:
        raise UsageError(f"{option} {out}: is the current folder or contains it; choose a new folder, e.g. {option} out/run")
    if resolved.parent == resolved or os.path.ismount(resolved):
        raise UsageError(f"{option} {out}: is a filesystem root or mount point; choose a folder inside it")


def written_by_vinebench(folder: Path) -> bool:
    """Whether ``folder`` holds :data:`MARKER` (written by :func:`output_dir` or :func:`mark_dir`)."""
    return (folder / MARKER).is_file()


def check_output_dir(out: str | os.PathLike, *, force: bool = False, option: str = "--out",
                     accept: tuple[str, ...] = ()) -> Path:
    """Check that ``out`` may be written as an output folder; return it as a Path.

    Refused (:class:`UsageError`): a file at ``out``; the current folder or an ancestor of it; a parent that
    cannot be made or written; a non-empty folder without :data:`MARKER` (unless ``force``). ``accept``
    names files whose presence also marks a folder as vinebench's (e.g. a trials run's ``options.json``).
    """
    out = Path(out)  # Path("") is ".": the current folder, refused below
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise UsageError(f"{option} {out}: exists and is not a folder")
        _refuse_special(out, option)
        try:
            entries = sorted(os.listdir(out))
        except OSError as exc:
            raise UsageError(f"{option} {out}: cannot read the folder: {_why(exc).lower()}") from None
        if entries and not force and not written_by_vinebench(out) and not any((out / a).exists() for a in accept):
            shown = ", ".join(repr(e) for e in entries[:3]) + (", ..." if len(entries) > 3 else "")
            raise UsageError(f"{option} {out}: folder holds {len(entries)} file{'s' if len(entries) != 1 else ''} "
                             f"vinebench did not write ({shown}); choose another folder, or pass --force to replace it")
    _check_parent(out, option)
    return out


def check_output_file(path: str | os.PathLike, *, option: str = "--out", suffix: str | None = None) -> Path:
    """Check that ``path`` may be written as an output file (it is replaced when it exists)."""
    path = Path(path)
    if str(path) == "" or path.name in ("", ".", ".."):
        raise UsageError(f"{option} {path}: expected a file name")
    if suffix is not None and path.suffix != suffix:
        raise UsageError(f"{option} {path}: expected a {suffix} file name")
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a folder; give a file name such as {path / ('out' + (suffix or '.json'))}")
    _check_parent(path, option)
    return path


def _make_parent(path: Path, option: str) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot create {path.parent}: {_why(exc).lower()}") from None


def marker_json(command: str, **extra: Any) -> dict[str, Any]:
    from vinebench import __version__

    return {"format": MARKER_FORMAT, "command": command, "version": __version__, **extra}


def mark_dir(folder: Path, command: str, **extra: Any) -> None:
    """Write :data:`MARKER` into ``folder`` (a folder that a command fills in place, e.g. ``trials``)."""
    write_json(folder / MARKER, marker_json(command, **extra))


@contextlib.contextmanager
def output_dir(out: str | os.PathLike, *, command: str, force: bool = False, option: str = "--out",
               accept: tuple[str, ...] = ()) -> Iterator[Path]:
    """Yield a temporary folder beside ``out``; on success it is marked and replaces ``out``; on any
    exception (Ctrl-C and SIGTERM included) it is removed and ``out`` is left as it was.

    The checks of :func:`check_output_dir` run first (call that one early too, before long work, so a bad
    path is refused before the work rather than after). OSErrors of the helper's own steps become
    :class:`UsageError` lines.
    """
    out = check_output_dir(out, force=force, option=option, accept=accept)
    _make_parent(out, option)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    except OSError as exc:
        raise UsageError(f"{option} {out}: cannot write in {out.parent}: {_why(exc).lower()}") from None
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; outputs are for people to read
        yield tmp
        write_json(tmp / MARKER, marker_json(command))
        old = None
        if out.exists():
            old = out.parent / f".{out.name}.old-{os.getpid()}"
            os.replace(out, old)
        try:
            os.replace(tmp, out)
        except BaseException:
            if old is not None:
                os.replace(old, out)
            raise
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if not _writing_error(exc, tmp) and exc.filename not in (str(out), str(tmp)):
            raise
        raise UsageError(os_error_line(exc, option, tmp, out)) from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def output_file(path: str | os.PathLike, *, option: str = "--out") -> Iterator[Path]:
    """Yield a temporary file path beside ``path`` (same suffix); on success it is renamed onto ``path``,
    on any exception it is removed. Checks as :func:`check_output_file`."""
    path = check_output_file(path, option=option)
    _make_parent(path, option)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.tmp-", suffix=path.suffix, dir=path.parent)
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot write in {path.parent}: {_why(exc).lower()}") from None
    os.close(fd)
    tmp = Path(name)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; match a plain open()
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if not _writing_error(exc, tmp) and exc.filename not in (str(path), str(tmp)):
            raise
        raise UsageError(os_error_line(exc, option, tmp, path)) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_output(path: str | os.PathLike, text: str, *, option: str = "--out") -> None:
    """Write a user-named output file atomically, with the checks of :func:`check_output_file`."""
    with output_file(path, option=option) as tmp:
        tmp.write_text(text)


def write_json(path: str | os.PathLike, data: Any) -> None:
    """Write JSON atomically (temporary file, then rename)."""
    atomic_write_text(path, json.dumps(data, indent=1) + "\n")


def parse_seed_range(text: str, option: str = "--seeds") -> range:
    """``A:B`` means seeds A to B-1; refuses empty, reversed or negative ranges."""
    try:
        a_s, b_s = text.split(":")
        a, b = int(a_s), int(b_s)
    except ValueError:
        raise UsageError(f"{option} {text!r}: expected A:B with integers (seeds A to B-1)") from None
    if a < 0 or b < 0:
        raise UsageError(f"{option} {text}: seeds are non-negative (A:B means seeds A to B-1, e.g. 0:10)")
    if b <= a:
        raise UsageError(f"{option} {text}: empty or reversed range (A:B means seeds A to B-1, so B must exceed A)")
    if b > MAX_SEED + 1:
        raise UsageError(f"{option} {text}: seeds are below 2**63")
    return range(a, b)


def check_seed(seed: int, option: str = "--seed") -> int:
    """A seed is a whole number in [0, 2**63) (:data:`sim.spec_limits.MAX_SEED`, the same as a spec's)."""
    if not 0 <= seed <= MAX_SEED:
        raise UsageError(f"{option} {seed}: seeds are non-negative whole numbers below 2**63")
    return seed


def add_force(parser) -> None:
    """``--force``: replace an existing output folder that vinebench did not write."""
    parser.add_argument("--force", action="store_true",
                        help="replace --out even when it is a non-empty folder that vinebench did not write")


def add_vine_source(parser):
    """The ``(--seed S | --vine FILE)`` pair shared by render, prune, trial, export-mjcf.

    Returns the mutually exclusive group, so a command can add another source (prune's ``--images``).
    """
    g = parser.add_mutually_exclusive_group(required=True)
    g.add_argument("--seed", type=int, help="generate the vine from this seed (default style)")
    g.add_argument("--vine", type=Path, help="a vinebench.vine/1 JSON file")
    return g


def load_vine_source(args) -> tuple["VineSpec", int]:  # noqa: F821
    """Return (vine, seed) for the ``--seed``/``--vine`` pair; a file's seed is 0 unless it says one."""
    from sim.spec import load_spec

    if args.vine is not None:
        vine = load_spec(args.vine)
        return vine, vine.extra.get("seed", 0)  # load_spec refuses a seed outside 0..2**63-1
    check_seed(args.seed)
    from sim.generator import generate

    return generate(args.seed), args.seed
