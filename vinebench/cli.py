"""The ``vinebench`` command line.

Each subcommand lives in ``vinebench/commands/<name>.py`` with ``add_parser(sub)``
and ``run(args) -> int``. Bad input (UsageError, SpecError, and an output path that
cannot be written) prints one line and exits with status 2; no traceback. Ctrl-C
exits with 130 and SIGTERM with 143, both after the command's temporary outputs are
removed (:mod:`vinebench.io`).
"""

from __future__ import annotations

import argparse
import errno
import importlib
import re
import signal
import sys

from vinebench.errors import BAD_INPUT_EXIT, UsageError

# Module names under vinebench.commands, in the order `vinebench --help` lists them.
COMMANDS = (
    "generate", "export_mjcf", "render", "dataset", "prune", "trial", "trials", "tools",
    "train", "eval_seg", "tune", "train_policy", "eval_policy",
)

#: Options whose value may look like a negative number range (``--seeds -1:2``): argparse would take
#: ``-1:2`` for an option, so main() glues such a value to its option for the range check to refuse.
RANGE_OPTIONS = ("--seeds", "--holdout")

#: OSErrors of the user's environment (paths, permissions, space), reported as one line.
USER_OS_ERRORS = frozenset({errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC, errno.EDQUOT, errno.ENOTDIR,
                            errno.EISDIR, errno.EBUSY, errno.EEXIST, errno.ENOENT, errno.ENAMETOOLONG, errno.ELOOP,
                            errno.EXDEV, errno.ENOTEMPTY, errno.EINVAL})


class Terminated(KeyboardInterrupt):
    """SIGTERM (a batch scheduler, ``timeout``): handled as Ctrl-C, so every cleanup path runs."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, status 2 (argparse prints usage too)
        self.exit(BAD_INPUT_EXIT, f"{self.prog}: error: {message}\n")


def _version() -> str:
    from vinebench import __version__

    return f"vinebench {__version__}"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="vinebench", description="Simulation-in-the-loop testbed for robotic grapevine winter pruning.")
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMANDS:
        mod = importlib.import_module(f"vinebench.commands.{name}")
        mod.add_parser(sub)
    return parser


def glue_ranges(argv: list[str]) -> list[str]:
    """``--seeds -1:2`` -> ``--seeds=-1:2`` (see :data:`RANGE_OPTIONS`)."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in RANGE_OPTIONS and i + 1 < len(argv) and re.fullmatch(r"-\d.*", argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


#: Set once SIGTERM arrives: raised inside third-party C code (numpy calling pycocotools' ``__array__``),
#: the Terminated can come out as that code's own error, which is then a consequence of the signal.
_SIGTERM_RECEIVED = False


def _terminate(signum, frame):  # noqa: ARG001
    global _SIGTERM_RECEIVED
    _SIGTERM_RECEIVED = True
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    from sim.spec import SpecError

    parser = build_parser()
    args = parser.parse_args(glue_ranges(list(sys.argv[1:] if argv is None else argv)))
    previous = None
    try:
        previous = signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread (a library call): leave signals alone
        pass
    try:
        return int(args.func(args) or 0)
    except (UsageError, SpecError) as exc:
        print(f"vinebench {args.command}: error: {exc}", file=sys.stderr)
        return BAD_INPUT_EXIT
    except OSError as exc:
        if exc.errno not in USER_OS_ERRORS:
            raise
        where = f"{exc.filename}: " if exc.filename is not None else ""
        print(f"vinebench {args.command}: error: {where}{(exc.strerror or str(exc)).lower()}", file=sys.stderr)
        return BAD_INPUT_EXIT
    except Terminated:
        print(f"vinebench {args.command}: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except Exception:
        if not _SIGTERM_RECEIVED:
            raise
        print(f"vinebench {args.command}: terminated", file=sys.stderr)
        return 128 + signal.SIGTERM
    except KeyboardInterrupt:
        print(f"vinebench {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
