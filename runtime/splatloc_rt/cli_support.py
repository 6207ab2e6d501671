"""What every ``splatloc-*`` console script shares: version, extras, help, logging.

Standard library only, so a launcher works on the base (device) install whatever
extras are missing:

- :func:`launch` is the console-script entry: ``--version`` answers at once, a
  missing extra ends in one line naming the ``pip install`` that fixes it (exit 2),
  otherwise the real ``main`` is imported and run. Which distributions an extra
  needs is read from the installed metadata, so ``pyproject.toml`` stays the one
  list.
- :func:`add_common_arguments` gives every parser ``--version``, ``-v`` and ``-q``;
  :func:`setup_logging` turns them into a ``logging`` level.
- :class:`HelpFormatter` prints an option's default once, after its help.
- :func:`fail` prints ``prog: error: message`` on one line and exits 2.
- :func:`progress` is a tqdm bar on a terminal and one log line per bar elsewhere
  (a log file, a pipe), so redirected output holds no carriage-return frames.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata as md
import logging
import re
import sys
import time
from collections.abc import Callable
from os import PathLike
from pathlib import Path

DISTRIBUTION = "splatloc"

_NAME = re.compile(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(?:\[([^\]]*)\])?")
_EXTRA = re.compile(r"""extra\s*==\s*["']([A-Za-z0-9_.-]+)["']""")


def version() -> str:
    """The installed distribution's version (``0+unknown`` from a bare checkout)."""
    try:
        return md.version(DISTRIBUTION)
    except md.PackageNotFoundError:
        return "0+unknown"


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def extra_requirements(extra: str) -> list[str]:
    """Distribution names the extra ``extra`` brings, self-references expanded
    (``splatloc[train]`` inside ``export``). Empty when the metadata is absent."""
    try:
        reqs = md.requires(DISTRIBUTION) or []
    except md.PackageNotFoundError:
        return []
    out: list[str] = []
    todo, seen = [extra], set()
    while todo:
        want = todo.pop()
        if want in seen:
            continue
        seen.add(want)
        for req in reqs:
            spec, _, marker = req.partition(";")
            m = _EXTRA.search(marker)
            if m is None or m.group(1) != want:
                continue
            name_m = _NAME.match(spec)
            if name_m is None:
                continue
            name, extras = name_m.group(1), name_m.group(2)
            if _canonical(name) == DISTRIBUTION:
                todo += [e.strip() for e in (extras or "").split(",") if e.strip()]
            elif name not in out:
                out.append(name)
    return out


def missing_distributions(extra: str) -> list[str]:
    """The distributions of ``extra`` that are not installed."""
    missing = []
    for name in extra_requirements(extra):
        try:
            md.version(name)
        except md.PackageNotFoundError:
            missing.append(name)
    return missing


def install_hint(extra: str) -> str:
    return f"pip install '{DISTRIBUTION}[{extra}]'"


def launch(prog: str, extra: str | None, target: str) -> Callable[[], int]:
    """A console-script entry point for ``target`` (``"module:function"``).

    The returned function answers ``--version`` itself, then (when ``extra`` is
    given and some of its distributions are missing) prints one line
    ``prog: needs ... : pip install 'splatloc[extra]'`` and returns 2, before the
    target module (and its heavy imports) is loaded.
    """

    def entry() -> int:
        argv = sys.argv[1:]
        if "--version" in argv:
            print(f"{prog} {version()}")
            return 0
        if extra is not None:
            missing = missing_distributions(extra)
            if missing:
                print(
                    f"{prog}: needs {', '.join(missing)} (not installed): "
                    f"{install_hint(extra)}",
                    file=sys.stderr,
                )
                return 2
        module, _, func = target.partition(":")
        return getattr(importlib.import_module(module), func)()

    entry.__name__ = f"launch_{prog.replace('-', '_')}"
    return entry


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``(default: X)`` after every option's help, once: not when the help already
    says what the default is, nor for flags (their default is always off)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (
            "default" in text.lower()
            or action.default in (None, argparse.SUPPRESS, [], ())
            or isinstance(action.default, bool)
            or isinstance(action, argparse._CountAction)
            or not action.option_strings
        ):
            return text
        return f"{text} (default: %(default)s)"


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """``--version``, ``-v/--verbose`` (repeatable) and ``-q/--quiet``."""
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    parser.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=0,
        help="more log output (-vv: debug)",
    )
    parser.add_argument(
        "-q",
        "--quiet",
        action="store_true",
        help="warnings and errors only, no progress bars",
    )


def setup_logging(args: argparse.Namespace) -> int:
    """Configure the root logger from ``-v``/``-q``; returns the level.

    Messages go to stderr as ``prog: message`` (results and tables stay on stdout).
    """
    if getattr(args, "quiet", False):
        level = logging.WARNING
    elif getattr(args, "verbose", 0) >= 2:
        level = logging.DEBUG
    else:
        level = logging.INFO
    logging.basicConfig(level=level, format="%(message)s", force=True)
    return level


def check_map_path(path: str | PathLike) -> str | None:
    """What is wrong with ``path`` as a map file argument before it is read (None:
    nothing yet; the reader then checks the contents)."""
    p = Path(path)
    if not p.exists():
        return f"map {p} does not exist"
    if p.is_dir():
        return f"map {p} is a folder, not a .slmap file"
    return None


def fail(prog: str, message: str) -> int:
    """Print ``prog: error: message`` on one line to stderr; the exit code (2)."""
    text = " ".join(str(message).split())
    print(f"{prog}: error: {text}", file=sys.stderr)
    return 2


class _LogBar:
    """The part of tqdm's interface the toolkit uses, as one ``logging`` line when
    the bar ends: ``desc: 150 frame in 30.2 s (loss=0.12)``."""

    def __init__(
        self, iterable=None, *, total=None, desc="", unit="it", silent=False, **_
    ):
        self.iterable, self.total, self.desc, self.unit = iterable, total, desc, unit
        self.n, self._postfix, self._t0 = 0, "", time.perf_counter()
        self._closed = silent

    def __iter__(self):
        try:
            for x in self.iterable:
                yield x
                self.n += 1
        finally:
            self.close()

    def __len__(self) -> int:
        return len(self.iterable) if self.total is None else self.total

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_postfix(self, ordered_dict=None, refresh: bool = True, **kw) -> None:
        items = {**(ordered_dict or {}), **kw}
        self._postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self._postfix = s

    def set_description(self, desc: str | None = None, refresh: bool = True) -> None:
        self.desc = desc or ""

    def refresh(self) -> None:
        pass

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        t = time.perf_counter() - self._t0
        tail = f" ({self._postfix})" if self._postfix else ""
        logging.getLogger("splatloc.progress").info(
            f"{self.desc or 'progress'}: {self.n} {self.unit} in {t:.1f} s{tail}"
        )


def progress(iterable=None, *, disable: bool = False, **kw):
    """A tqdm progress bar on a terminal (stderr is a TTY); elsewhere a stand-in
    that logs one line when it ends. ``disable=True``: nothing at all."""
    if not disable and sys.stderr.isatty():
        from tqdm import tqdm

        return tqdm(iterable, **kw)
    return _LogBar(iterable, silent=disable, **kw)
