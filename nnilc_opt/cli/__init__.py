"""The ``nnilc-opt`` command: one parser, one error contract, a module per command group.

* :mod:`~nnilc_opt.cli.types` — argument types (output folders, seeds, durations, counts), checked before any work;
* :mod:`~nnilc_opt.cli.campaign` — ``simulate``, ``run``, ``bench``;
* :mod:`~nnilc_opt.cli.check` — ``check`` (and :func:`~nnilc_opt.cli.check.check_config`);
* :mod:`~nnilc_opt.cli.log` — ``log convert | validate``, ``identify``;
* :mod:`~nnilc_opt.cli.nn` — ``train-nn``; :mod:`~nnilc_opt.cli.reproduce` — ``reproduce``;
* :mod:`~nnilc_opt.cli.session` — ``session init | next | emulate-trial | show``, ``replay``;
* :mod:`~nnilc_opt.cli.rig` — ``rig run | emulate``; :mod:`~nnilc_opt.cli.sweep` — ``sweep``.
"""

from __future__ import annotations

import argparse
import os
import sys

from ..errors import NnilcError
from .types import duration_s, output_dir, seed  # noqa: F401 - re-exported

__all__ = ["main", "build_parser", "output_dir", "seed", "duration_s"]


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, ``PROG: error: MESSAGE``, exit status 2."""

    def error(self, message):  # noqa: D102 - argparse API
        self.exit(2, f"{self.prog}: error: {_one_line(message)} (see {self.prog} --help)\n")


def _one_line(text) -> str:
    return "; ".join(line.strip() for line in str(text).splitlines() if line.strip())


def build_parser() -> argparse.ArgumentParser:
    """The ``nnilc-opt`` parser: every command group's sub-commands (``docs/cli.md`` is generated from it)."""
    p = _Parser(prog="nnilc-opt", description="Neural-network-augmented, optimization-centric ILC.")
    sub = p.add_subparsers(dest="cmd", required=True)

    _extra_commands(sub)
    return p


def _extra_commands(sub) -> None:
    """Every command group registers its sub-commands; their work modules are imported when a command runs."""
    from . import campaign, check, commission, log, nn, reproduce, rig, session, sweep

    for group in (campaign, check, commission, log, nn, reproduce, session, rig, sweep):
        group.register(sub)


def _check_references(config: str) -> None:
    """The stat-only refusals for the ``csv:`` references of a configuration (found in its TOML before the
    configuration package is imported; the loader checks them again, with their size bound of N rows)."""
    from ..errors import ConfigError
    from ..outputs import config_file_references
    from ..validation import check_file

    for where, path in config_file_references(config):
        check_file(path, ConfigError, f"{where}: ", "reference CSV file")


def _check_inputs(args) -> None:
    """The stat-only refusals of the bounded reader (:func:`nnilc_opt.validation.check_file`) for every input
    argument, before a command imports its modules: a FIFO, a device or an oversized file as an input is
    refused at once (the readers refuse it again, and check what ``os.stat`` cannot)."""
    from ..errors import ConfigError, LogFormatError
    from ..validation import CONFIG_MAX_BYTES, LOG_MAX_BYTES, MAP_MAX_BYTES, SIDECAR_MAX_BYTES, check_file

    sub = getattr(args, "session_cmd", None) or getattr(args, "rig_cmd", None) or getattr(args, "log_cmd", None)
    if getattr(args, "config", None):
        check_file(args.config, ConfigError, "", "configuration file", max_bytes=CONFIG_MAX_BYTES)
        _check_references(args.config)
    for name in ("map", "validate_map"):
        if getattr(args, name, None):
            check_file(getattr(args, name), LogFormatError, "map file ", "MAP file (TOML)", max_bytes=MAP_MAX_BYTES)
    logs = ("input", "validate") + (() if sub == "emulate-trial" else ("log",))  # emulate-trial's --log is written
    for name in logs:
        v = getattr(args, name, None)
        if isinstance(v, str) and v:
            check_file(v, LogFormatError, "", "log file or folder of CSV files", max_bytes=LOG_MAX_BYTES,
                       directory=True)
    if args.cmd in ("session", "replay") and sub != "init" and getattr(args, "session", None):
        check_file(args.session, ConfigError, "session: ", "session file")
        check_file(f"{args.session}.meta.json", ConfigError, "--session: ", "session meta file",
                   max_bytes=SIDECAR_MAX_BYTES)
    if getattr(args, "signal", None):
        check_file(args.signal, LogFormatError, "", "next-signal CSV")


def main(argv=None) -> int:
    """Run ``nnilc-opt``; every expected error is one line ``nnilc-opt CMD: error: ...`` and exit status 2.

    Expected errors: bad input (every :class:`~nnilc_opt.errors.NnilcError`), bad arguments (argparse),
    and operating-system errors on a named file (an unreadable input, an unwritable output). Any other
    exception is a bug and keeps its traceback.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        _check_inputs(args)
        return int(args.func(args) or 0)
    except BrokenPipeError:
        # the reader of our output went away (``nnilc-opt session show | head``): not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0
    except NnilcError as exc:
        print(f"nnilc-opt {args.cmd}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        if exc.filename is None:
            raise
        names = exc.filename if exc.filename2 is None else f"{exc.filename} -> {exc.filename2}"
        print(f"nnilc-opt {args.cmd}: error: {names}: {exc.strerror or exc}", file=sys.stderr)
        return 2


