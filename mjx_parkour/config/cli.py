"""The command line of every entry point: ``key=value`` items over a frozen dataclass.

Each entry point (train, distill, evaluate, render, export, plot, terrain_picture) declares its
arguments as a frozen dataclass and parses them here, with the machinery of training configs
(``configlib.from_items``: values parsed by the field's type, non-finite floats refused, an
unknown key answered with the valid ones). A bad argument prints ``error: ...`` on stderr and
exits with status 2; ``-h``/``--help`` prints the module's doc and every key with its type,
default and the line the dataclass's ``Attributes:`` section gives it. ``setup_cli_logging``
puts our own log lines on the terminal and other libraries' (orbax's, absl's) in a run's log
file only (``attach_log_file``).
"""

from __future__ import annotations

import dataclasses
import inspect
import logging
import os
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn, TypeVar

from mjx_parkour.config import configlib
from mjx_parkour.config.parse import type_name

HELP_FLAGS = ("-h", "--help")
BAD_INPUT = 2  # the exit status of every entry point for bad arguments, paths or checkpoints
INTERRUPTED = 130  # the exit status of a run stopped by Ctrl-C

T = TypeVar("T")


def argv_or_sys(argv: Sequence[str] | None) -> list[str]:
    """``argv`` as a list, or the process's arguments after the program name for None."""
    return sys.argv[1:] if argv is None else list(argv)


def wants_help(argv: Sequence[str]) -> bool:
    return any(item in HELP_FLAGS for item in argv)


def parse(cls: type[T], argv: Sequence[str], *, positional: str | None = None) -> T:
    """Builds ``cls`` from ``key=value`` items (see ``configlib.from_items``).

    Args:
        cls: the entry point's frozen dataclass of arguments.
        argv: command-line items, without the program name.
        positional: a ``tuple[str, ...]`` field that takes the items without ``=`` (plot's run
            directories), as ``A B`` or as ``name=A,B``.
    Raises:
        configlib.ConfigError: an item that is not ``key=value`` (an ``--option`` names the
            ``key=value`` it may mean), or anything ``from_items`` refuses.
    """
    fields = {f.name for f in dataclasses.fields(cls) if f.init}
    items, loose = [], []
    for item in argv:
        key, sep, _ = item.partition("=")
        if sep and key.strip():
            items.append(item)
        elif positional is not None and not item.startswith("-"):
            loose.append(item)
        else:
            raise configlib.ConfigError(_not_key_value(item, fields))
    values = {positional: tuple(loose)} if loose else None
    return configlib.from_items(cls, items, values)


def _not_key_value(item: str, fields: set[str]) -> str:
    guess = item.lstrip("-").replace("-", "_")
    hint = f" (did you mean {guess}=...?)" if guess in fields and item.startswith("-") else ""
    return f"argument {item!r} is not of the form key=value{hint}; valid keys: " + ", ".join(
        sorted(fields)
    )


def run(
    cls: type[T],
    body: Callable[[T], int],
    argv: Sequence[str] | None,
    doc: str,
    *,
    positional: str | None = None,
    errors: tuple[type[Exception], ...] = (OSError, ValueError),
) -> int:
    """An entry point: ``--help``, or parse the arguments and return ``body(args)``'s status.

    Args:
        cls, positional: as :func:`parse`'s.
        body: the entry point's work on its parsed arguments; returns the exit status.
        argv: the command line after the program name (None: ``sys.argv[1:]``).
        doc: the module's doc, printed above the keys by ``--help``.
        errors: exceptions of ``body`` that are bad input: printed as ``error: ...`` with
            status 2 (a ``ConfigError`` of the arguments always is).
    """
    argv = argv_or_sys(argv)
    if wants_help(argv):
        print(help_text(cls, doc))
        return 0
    try:
        return body(parse(cls, argv, positional=positional))
    except (configlib.ConfigError, *errors) as e:
        return fail(e)


# The KeyboardInterrupts of this process, kept referenced until it ends: see exit_process.
_INTERRUPTS: list[BaseException] = []


def interrupted(error: BaseException, message: str) -> int:
    """Prints ``message`` on stderr and returns ``INTERRUPTED``, keeping ``error`` (and the frames
    of its traceback) referenced until the process ends (:func:`exit_process` says why)."""
    _INTERRUPTS.append(error)
    print(message, file=sys.stderr)
    return INTERRUPTED


def exit_process(status: int) -> NoReturn:
    """Ends the process with ``status``: after Ctrl-C (``INTERRUPTED``) without the interpreter's
    teardown, once the log files and the terminal are flushed.

    jaxlib's compile polls for signals, so Ctrl-C raises KeyboardInterrupt out of it while XLA
    goes on compiling on its own thread, from inputs that the raising frames hold. Freeing those
    frames, or tearing the interpreter down, under that thread crashes (SIGSEGV); so the
    interrupt stays referenced (:func:`interrupted`) and the process ends here. The run has
    closed its own files (metrics, checkpoints) by then.
    """
    if status != INTERRUPTED:
        sys.exit(status)
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


def fail(error: Exception | str) -> int:
    """Prints ``error: ...`` on stderr; returns the bad-input exit status."""
    print(f"error: {error}", file=sys.stderr)
    return BAD_INPUT


def help_text(cls: type, doc: str, *, config: Any = None) -> str:
    """The module doc, then a line per key of ``cls``: name, type, default and what it is (the
    first sentence of its ``Attributes:`` entry).

    Args:
        config: a config dataclass whose fields the same command line overrides (train's
            ``TrainConfig``); its keys follow, dotted, with its values as the defaults.
    """
    rows = _rows(cls, None)
    text = [doc.strip(), "", "keys (key=value):", *_table(rows)]
    if config is not None:
        name = type(config).__name__
        text += ["", f"overrides of the config (key.sub=value; {name}'s defaults shown):"]
        text += _table(_rows(type(config), config))
    return "\n".join(text)


def _rows(cls: type, values: Any, prefix: str = "") -> list[tuple[str, str, str, str]]:
    hints = configlib.type_hints(cls)
    docs = field_docs(cls)
    rows = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        value = getattr(values, f.name) if values is not None else _default(f)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            rows += _rows(type(value), value, f"{prefix}{f.name}.")
            continue
        shown = "(required)" if value is dataclasses.MISSING else _show(value)
        tp = type_name(hints.get(f.name, Any))
        rows.append((prefix + f.name, tp, shown, docs.get(f.name, "").split(". ")[0]))
    return rows


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _show(value: Any) -> str:
    """A value as the command line spells it: ``none``, ``(512,256)``, ``rocky_field``."""
    plain = value if isinstance(value, list) else configlib.to_dict(value)
    if isinstance(plain, list):
        return "(" + ",".join(map(_show, plain)) + ")"
    if isinstance(plain, bool):
        return str(plain).lower()
    return "none" if plain is None else str(plain) or "''"


def _table(rows: list[tuple[str, str, str, str]]) -> list[str]:
    widths = [max((len(row[i]) for row in rows), default=0) for i in range(3)]
    return [
        "  "
        + "  ".join(cell.ljust(w) for cell, w in zip(row[:3], widths, strict=True))
        + "  "
        + row[3]
        for row in rows
    ]


def field_docs(cls: type) -> dict[str, str]:
    """Each field's entry in the ``Attributes:`` sections of ``cls`` and its bases, on one line
    (Google style: ``name: text``, continued on deeper-indented lines)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        lines = [line.rstrip() for line in inspect.cleandoc(klass.__doc__ or "").splitlines()]
        if "Attributes:" not in lines:
            continue
        indent, name = None, None
        for line in lines[lines.index("Attributes:") + 1 :]:
            depth = len(line) - len(line.lstrip())
            indent = depth if indent is None else indent
            if not line or depth < indent:
                break
            key, sep, text = line.strip().partition(":")
            if depth == indent and sep and key.isidentifier():
                name, docs[key] = key, text.strip()
            elif depth > indent and name is not None:
                docs[name] = f"{docs[name]} {line.strip()}"
    return docs


# Loggers whose records go to the run's log file only (orbax logs hundreds of lines a save,
# tensorboardX a warning per non-finite scalar); py.*: what Python would print, see below.
_NOISY_LOGGERS = (
    "absl",
    "orbax",
    "asyncio",
    "etils",
    "tensorstore",
    "tensorboardX",
    "py.unraisable",
    "py.thread",
)


class _TerminalFilter(logging.Filter):
    """Our records; other libraries' warnings, except the noisy ones (those: log file only)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if getattr(record, "file_only", False):
            return False
        if record.name.startswith("mjx_parkour"):
            return True
        return record.levelno >= logging.WARNING and not record.name.startswith(_NOISY_LOGGERS)


def _log_unraisable(unraisable) -> None:
    # asyncio coroutines that orbax abandons on a failed read print "Exception ignored in"
    # blocks at exit; they go to the log file.
    logging.getLogger("py.unraisable").warning(
        "%s: %s",
        unraisable.err_msg or "Exception ignored in",
        unraisable.object,
        exc_info=(unraisable.exc_type, unraisable.exc_value, unraisable.exc_traceback),
    )


def _log_thread_exception(args: threading.ExceptHookArgs) -> None:
    # A library's worker thread that dies (tensorboardX's event writer on a full disk) would
    # print its traceback on the terminal; the error that matters reaches the run's own code.
    if args.exc_type is SystemExit:
        return
    name = args.thread.name if args.thread is not None else "a thread"
    logging.getLogger("py.thread").warning(
        "exception in thread %s", name, exc_info=(args.exc_type, args.exc_value, args.exc_traceback)
    )


def setup_cli_logging() -> None:
    """Our own progress lines on the terminal, and other libraries' warnings except orbax's,
    absl's, asyncio's and tensorboardX's, which (with everyone's INFO, and the tracebacks of
    threads that die) go only to a log file if one is attached (:func:`attach_log_file`).
    force: importing orbax installs a root handler, which would make basicConfig a no-op."""
    terminal = logging.StreamHandler(sys.stderr)
    terminal.setFormatter(logging.Formatter("%(message)s"))
    terminal.addFilter(_TerminalFilter())
    logging.basicConfig(level=logging.INFO, handlers=[terminal], force=True)
    sys.unraisablehook = _log_unraisable
    threading.excepthook = _log_thread_exception


class _LogFile(logging.FileHandler):
    """A log file that, when it cannot be written (a full disk), says so on the terminal once
    instead of printing a traceback for every record; it keeps trying."""

    _warned = False

    def flush(self) -> None:
        try:
            super().flush()
        except OSError as e:
            self._warn(e)

    def close(self) -> None:
        try:
            super().close()  # the file's own close flushes once more
        except OSError as e:
            self._warn(e)

    def handleError(self, record: logging.LogRecord) -> None:  # noqa: N802 - logging's name
        error = sys.exc_info()[1]
        if isinstance(error, OSError):
            self._warn(error)
        else:
            super().handleError(record)

    def _warn(self, error: OSError) -> None:
        if not self._warned:
            self._warned = True
            print(
                f"warning: cannot write the log file {self.baseFilename!r}: "
                f"{error.strerror or error}; its lines are lost while it cannot",
                file=sys.stderr,
            )


def attach_log_file(path: Path) -> logging.Handler:
    """Sends every log record at INFO and above to ``path`` too (appending); returns its handler.

    Raises:
        OSError: the file cannot be opened (one line, naming it).
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handler = _LogFile(path)
    except OSError as e:
        raise OSError(f"cannot write {str(path)!r}: {e.strerror or e}") from e
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logging.getLogger().addHandler(handler)
    return handler
