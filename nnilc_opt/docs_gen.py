"""Generated documentation: the command-line reference ``docs/cli.md`` from the argparse parser, and
the key tables of ``docs/config.md`` from the configuration schema.

``python -m nnilc_opt.docs_gen cli > docs/cli.md`` regenerates the first page; ``tests/test_docs.py``
fails when the committed page differs from what :func:`cli_reference` writes for the current
parser, and when an option has no description.

``python -m nnilc_opt.docs_gen config docs/config.md --write`` rewrites the key tables of the
configuration page between its ``<!-- generated: NAME -->`` markers from
:mod:`nnilc_opt.config.tables` (:func:`config_reference`; without ``--write`` the page is printed);
the prose around them is kept. ``tests/test_docs.py`` fails when a table differs from the schema.

``python -m nnilc_opt.docs_gen record NAME`` runs one of the recorded runs of :data:`RECORDS` (a
benchmark group, the CLI stability check) and writes ``docs/runs/NAME.json`` with the date, the
machine's load and the numbers; the timings the docs state cite these records (``<!-- source: ... -->``)
and ``tests/test_docs.py`` compares them.

The page walks :func:`nnilc_opt.cli.build_parser` and every sub-parser (nested ones too, e.g.
``nnilc-opt session init``) and lists, per command, its usage line and one row per argument: the
flag(s) with the metavar, whether it is required, the default, the allowed choices and the help
text. An argument whose parser gives no ``help=`` text is described by :data:`EXTRA_HELP` (keyed by
command path and flag); the help text in the parser is preferred, so an entry here is dropped once
the parser has its own (the test refuses stale entries).
"""

from __future__ import annotations

import argparse
import re
import sys

__all__ = ["EXTRA_HELP", "RECORDS", "cli_reference", "record", "record_value", "fill_sources", "SourceError", "config_reference", "iter_commands", "describe", "undocumented_arguments", "stale_extra_help", "main"]

#: Descriptions of the arguments whose parser has no ``help=`` text, keyed by
#: ``(command path, flag or positional name)``.
EXTRA_HELP: dict[tuple[str, str], str] = {
    ("simulate", "--duration"): "trial length in s (at most the configuration's limit of samples at 1 kHz)",
    ("simulate", "--seed"): "seed of the sensor noise, an integer in [0, 2**32)",
    ("simulate", "--out"): "output folder: `metrics.json` and `trial.png`",
    ("run", "config"): "TOML run configuration (`docs/config.md`)",
    ("run", "--out"): "output folder: `metrics.json`, `run.json`, the campaign log and figures",
    ("run", "--quiet"): "do not print one line per trial",
    ("bench", "--json"): "print the cases as JSON instead of one line each",
    ("identify", "--json"): "print the full result as JSON instead of a summary",
    ("identify", "--validate-map"): "MAP.toml for the `--validate` log",
    ("check", "config"): "TOML run configuration; its `[stability]` table sets the uncertainty set and N",
    ("check", "--json"): "print the report as JSON (`docs/stability.md`, section 10) instead of the go/no-go text",
    ("check", "--plot"): "write the stability figures (Bode, Nyquist, singular values, robust) into DIR",
    ("check", "--variant"): "name of the variant to check (default: the first)",
    ("check", "--no-robust"): "skip the uncertainty set: nominal and noise analysis only",
    ("reproduce", "--out"): "output folder: `REPORT.md`, figures, `metrics.json`",
    ("reproduce", "--quick"): "the reduced form of every study (what CI runs)",
    ("train-nn", "config"): "TOML configuration with an `[nn]` table (`docs/config.md`, `docs/nn.md`)",
    ("train-nn", "--out"): "output folder: the model file and its training metrics",
    ("log convert", "IN"): "input log: `.mat` / CSV (with `--map`) or HDF5",
    ("log convert", "--out"): "HDF5 campaign log to write (atomically; never the input)",
    ("log validate", "LOG"): "log to read and check (partial trials included)",
    ("session init", "config"): "TOML run configuration of the rig, law and task",
    ("session init", "--variant"): "variant of the configuration to run (default: the first)",
    ("session next", "log"): "campaign log holding the trial the session issued (HDF5, or `.mat` / CSV with `--map`)",
    ("session next", "--session"): "session state file (updated atomically)",
    ("session next", "--out"): "CSV of the next learned signal (+ `.json` sidecar)",
    ("session next", "--variant"): "variant of the configuration (default: the session's)",
    ("session emulate-trial", "--session"): "session state file",
    ("session emulate-trial", "--config"): "default: the configuration the session was started with",
    ("session show", "--session"): "session state file",
    ("replay", "log"): "campaign log (HDF5, or `.mat` / CSV with `--map`)",
    ("replay", "--config"): "TOML run configuration of the law",
    ("replay", "--out"): "CSV of the next learned signal (+ `.json` sidecar)",
    ("replay", "--variant"): "variant of the configuration (default: the first)",
}


def _subparsers(parser: argparse.ArgumentParser) -> list[tuple[str, str, argparse.ArgumentParser]]:
    """``(name, help, parser)`` of the sub-commands of ``parser``, in registration order."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            for name, sub in action.choices.items():
                out.append((name, helps.get(name, ""), sub))
    return out


def iter_commands(parser: argparse.ArgumentParser | None = None, path: tuple[str, ...] = ()):
    """Yield ``(path, help, parser)`` for every command and nested sub-command, depth first.

    ``path`` is the tuple of sub-command names (``()`` for ``nnilc-opt`` itself).
    """
    if parser is None:
        from .cli import build_parser

        parser = build_parser()
    for name, text, sub in _subparsers(parser):
        yield path + (name,), text, sub
        yield from iter_commands(sub, path + (name,))


def _arguments(parser: argparse.ArgumentParser) -> list[argparse.Action]:
    return [a for a in parser._actions
            if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction))]


def _flag(action: argparse.Action) -> str:
    """The key of an argument in :data:`EXTRA_HELP`: its longest flag, or its positional name."""
    if action.option_strings:
        return max(action.option_strings, key=len)
    return action.metavar or action.dest


def describe(command: tuple[str, ...], action: argparse.Action) -> str:
    """The description of one argument: the parser's help text, else :data:`EXTRA_HELP`, else ``""``."""
    if action.help and action.help != argparse.SUPPRESS:
        return action.help.replace("%%", "%")
    return EXTRA_HELP.get((" ".join(command), _flag(action)), "")


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _code(text: str) -> str:
    return "`" + text.replace("|", "\\|") + "`"


def _row(command: tuple[str, ...], a: argparse.Action) -> str:
    if a.option_strings:
        name = ", ".join(a.option_strings)
        if a.nargs != 0:
            name += " " + (a.metavar or a.dest.upper())
    else:
        name = a.metavar or a.dest
    default = ""
    if a.option_strings and a.nargs != 0 and a.default is not None and a.default != argparse.SUPPRESS:
        default = _code(str(a.default))
    req = "yes" if (a.required or not a.option_strings) else ""
    choices = ", ".join(_code(str(c)) for c in a.choices) if a.choices else ""
    return f"| {_code(name)} | {req} | {default} | {choices} | {_cell(describe(command, a))} |"


def _usage(parser: argparse.ArgumentParser) -> str:
    fmt = argparse.HelpFormatter(parser.prog, width=10_000)
    fmt.add_usage(parser.usage, parser._actions, parser._mutually_exclusive_groups, prefix="")
    return " ".join(fmt.format_help().split())


def cli_reference() -> str:
    """The Markdown text of ``docs/cli.md`` for the current parser."""
    from .cli import build_parser

    top = build_parser()
    lines = [
        "# Command-line reference (`nnilc-opt`)",
        "",
        "<!-- Generated by `python -m nnilc_opt.docs_gen cli > docs/cli.md` from `nnilc_opt.cli.build_parser()`;",
        "     do not edit by hand: tests/test_docs.py fails when this page and the parser differ. -->",
        "",
        "Generated from the argparse parser (`python -m nnilc_opt.docs_gen cli > docs/cli.md`). Every command",
        "prints its own help with `nnilc-opt COMMAND --help`. Errors are one line, `nnilc-opt COMMAND: error: ...`,",
        "with exit status 2. Worked examples: [README](../README.md#command-line),",
        "[real rig](howto-real-rig.md), [log format](log-format.md), [stability](stability.md).",
        "",
        "| command | what it does |",
        "|---|---|",
    ]
    commands = list(iter_commands(top))
    for path, text, _ in commands:
        anchor = "nnilc-opt-" + "-".join(path)
        lines.append(f"| [`nnilc-opt {' '.join(path)}`](#{anchor}) | {_cell(text)} |")
    for path, text, parser in commands:
        lines += ["", f"## `nnilc-opt {' '.join(path)}`", ""]
        if text:
            lines += [text[0].upper() + text[1:] + ".", ""]
        lines += ["```", _usage(parser), "```", ""]
        args = _arguments(parser)
        subs = _subparsers(parser)
        if subs:
            lines.append("Sub-commands: " + ", ".join(f"`{n}`" for n, _, _ in subs) + ".")
            lines.append("")
        if args:
            lines += ["| argument | required | default | choices | description |", "|---|---|---|---|---|"]
            lines += [_row(path, a) for a in args]
    return "\n".join(lines) + "\n"


def undocumented_arguments() -> list[str]:
    """``"command flag"`` of every argument that has neither help text nor an :data:`EXTRA_HELP` entry."""
    return [f"{' '.join(path)} {_flag(a)}" for path, _, p in iter_commands() for a in _arguments(p)
            if not describe(path, a)]


def stale_extra_help() -> list[str]:
    """:data:`EXTRA_HELP` keys that name no argument, or an argument that now has its own help text."""
    live = {(" ".join(path), _flag(a)): bool(a.help) for path, _, p in iter_commands() for a in _arguments(p)}
    return [f"{c} {f}" for (c, f) in EXTRA_HELP if (c, f) not in live or live[(c, f)]]


def config_reference(page: str) -> str:
    """The text of ``docs/config.md`` (given as ``page``) with its generated key tables rewritten."""
    from .config.docs import update_page

    return update_page(page)


#: The runs the docs cite by name, each recorded by ``python -m nnilc_opt.docs_gen record NAME``
#: into ``docs/runs/NAME.json`` (what they run; the docs test compares the pages' numbers with them).
RECORDS = {
    "bench-stability": "nnilc-opt bench --only stability --json (docs/stability.md, section 6)",
    "bench-simulate": "nnilc-opt bench --only simulate --json (docs/rig-model.md, the compiled route)",
    "bench-nn": "nnilc-opt bench --only nn --json (docs/nn.md, Speed)",
    "bench-rig-serial": "nnilc-opt bench --only rig-serial --json (docs/rig-protocol.md)",
    "bench-import": "nnilc-opt bench --only import --json (docs/install.md, Import time)",
    "bench-sweep": "nnilc-opt bench --only sweep --json (docs/sweep.md, Throughput)",
    "check-cli": "nnilc-opt check examples/paper_single_task.toml, with and without --no-robust, "
                 "from the repository root (docs/stability.md, sections 5 and 8)",
}


def _machine() -> dict:
    import datetime
    import os
    import platform

    return {"recorded_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "python": platform.python_version(), "machine": platform.machine(), "cpu_count": os.cpu_count(),
            "load_average_1min": round(os.getloadavg()[0], 2)}


def record(name: str) -> dict:
    """Run the recorded run ``name`` of :data:`RECORDS` and return its record (JSON-able)."""
    import json
    import os
    import subprocess
    import time

    from .resources import checkout_root

    if name not in RECORDS:
        raise KeyError(f"record: {name!r} is not one of {sorted(RECORDS)}")
    out = {"name": name, "what": RECORDS[name], **_machine()}
    if name.startswith("bench-"):
        from .benchmarks import run_benchmarks

        out["cases"] = run_benchmarks(only=name[len("bench-"):])
    else:
        root = checkout_root()
        if root is None:
            raise RuntimeError("record check-cli: needs a source checkout (examples/paper_single_task.toml)")
        runs = []
        for run_name, extra in (("check", []), ("check-no-robust", ["--no-robust"])):
            cmd = ["check", "examples/paper_single_task.toml", "--json", *extra]
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, "-m", "nnilc_opt.cli", *cmd], cwd=root, capture_output=True,
                               text=True, check=True, env={**os.environ, "MPLBACKEND": "Agg"})
            wall = time.perf_counter() - t0
            doc = json.loads(p.stdout)
            runs.append({"name": run_name, "command": "nnilc-opt " + " ".join(cmd), "wall_s": wall,
                         "verdict": doc["verdict"], "go": doc["go"], "timings": doc["timings"]})
        out["runs"] = runs
    out["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    return out


#: A number of the prose and the record it comes from: ``NUMBER [UNIT]<!-- source: FILE KEY -->``.
SOURCE_RE = re.compile(r"(?P<num>[-+]?\d[\d,]*(?:\.\d+)?(?:[eE][-+]?\d+)?)(?P<sp>\s*)(?P<unit>µs|us|ms|s|min|MiB)?"
                       r"(?P<bold>\**)(?P<sp2>\s*)<!--\s*source:\s*(?P<file>\S+)\s+(?P<key>\S+)\s*-->")
#: the unit a number is written in, for a record value in seconds (a key ending in ``_s``)
UNIT_SCALE = {None: 1.0, "s": 1.0, "ms": 1e3, "µs": 1e6, "us": 1e6, "min": 1 / 60, "MiB": 1.0}


class SourceError(LookupError):
    """A sourced number whose record or key does not exist (the message names the file and the key)."""


def record_value(doc, key: str) -> float:
    """The number at ``key`` of a JSON record: a dotted path, ``[NAME]`` selects the element of a list
    whose ``name`` is NAME, ``sum:PATH`` sums the numbers of a table, ``KEY*FACTOR`` scales."""
    key, _, factor = key.partition("*")
    total = key.startswith("sum:")
    obj = doc
    for part in re.findall(r"[^.\[\]]+|\[[^\]]+\]", key[4:] if total else key):
        if part.startswith("["):
            hits = [x for x in obj if isinstance(x, dict) and x.get("name") == part[1:-1]]
            if len(hits) != 1:
                raise SourceError(f"{key}: {len(hits)} list elements named {part[1:-1]!r}")
            obj = hits[0]
        elif isinstance(obj, list) and part.isdigit() and int(part) < len(obj):
            obj = obj[int(part)]
        elif isinstance(obj, dict) and part in obj:
            obj = obj[part]
        else:
            raise SourceError(f"{key}: no {part!r} in the record")
    if total:
        obj = sum(v for v in obj.values() if isinstance(v, (int, float)) and not isinstance(v, bool))
    if not isinstance(obj, (int, float)) or isinstance(obj, bool):
        raise SourceError(f"{key}: not a number ({obj!r})")
    return float(obj) * (float(factor) if factor else 1.0)


def fill_sources(page: str, root=None) -> str:
    """``page`` with every sourced number rewritten from its record, with the digits the page shows.

    A number followed by ``<!-- source: FILE KEY -->`` (``FILE`` relative to the repository, e.g.
    ``docs/runs/bench-stability.json``) is the record's value at ``KEY`` (:func:`record_value`), in the
    unit written after it when the key is in seconds (``_s``); only the digits change, so a page keeps
    its precision. ``python -m nnilc_opt.docs_gen sources PAGE --write`` does this after a new record.
    """
    import json
    from pathlib import Path

    from .resources import checkout_root

    base = Path(root) if root is not None else checkout_root()
    cache: dict = {}

    def one(m):
        f = base / m.group("file")
        if not f.is_file():
            raise SourceError(f"source {m.group('file')!r}: no such record (python -m nnilc_opt.docs_gen record NAME)")
        doc = cache.setdefault(f, json.loads(f.read_text(encoding="utf-8")))
        try:
            val = record_value(doc, m.group("key"))
        except SourceError as exc:
            raise SourceError(f"source {m.group('file')!r}, key {exc}") from None
        if m.group("key").partition("*")[0].endswith("_s"):
            val *= UNIT_SCALE[m.group("unit")]
        shown = m.group("num").replace(",", "")
        mant, _, exp = shown.lower().partition("e")
        decimals = len(mant.split(".")[1]) if "." in mant else 0
        if exp:
            num = f"{val:.{decimals}e}".replace("e-0", "e-").replace("e+0", "e")
        elif "," in m.group("num"):
            num = f"{round(val):,}"
        else:
            num = f"{val:.{decimals}f}"
        return num + m.group(0)[len(m.group("num")):]

    return SOURCE_RE.sub(one, page)


_USAGE = ("usage: python -m nnilc_opt.docs_gen cli > docs/cli.md\n"
          "       python -m nnilc_opt.docs_gen config docs/config.md [--write]\n"
          f"       python -m nnilc_opt.docs_gen record {{{','.join(RECORDS)}}}   (writes docs/runs/NAME.json)\n"
          "       python -m nnilc_opt.docs_gen sources PAGE [--write]   (its sourced numbers from their records)")


def main(argv: list[str] | None = None) -> int:
    """``python -m nnilc_opt.docs_gen cli``: print the CLI reference to stdout;
    ``python -m nnilc_opt.docs_gen config PAGE [--write]``: the configuration page with its tables regenerated
    (printed, or written back to ``PAGE``); ``python -m nnilc_opt.docs_gen record NAME``: run one of
    :data:`RECORDS` and write ``docs/runs/NAME.json``."""
    from pathlib import Path

    argv = sys.argv[1:] if argv is None else argv
    if argv == ["cli"]:
        sys.stdout.write(cli_reference())
        return 0
    if len(argv) in (2, 3) and argv[0] == "config" and argv[2:] in ([], ["--write"]):
        path = Path(argv[1])
        text = config_reference(path.read_text(encoding="utf-8"))
        if argv[2:]:
            path.write_text(text, encoding="utf-8")
        else:
            sys.stdout.write(text)
        return 0
    if len(argv) in (2, 3) and argv[0] == "sources" and argv[2:] in ([], ["--write"]):
        path = Path(argv[1])
        try:
            text = fill_sources(path.read_text(encoding="utf-8"))
        except SourceError as exc:
            print(f"python -m nnilc_opt.docs_gen sources: {path}: {exc.args[0]}", file=sys.stderr)
            return 2
        if argv[2:]:
            path.write_text(text, encoding="utf-8")
        else:
            sys.stdout.write(text)
        return 0
    if len(argv) == 2 and argv[0] == "record" and argv[1] in RECORDS:
        import json

        from .resources import checkout_root

        root = checkout_root()
        if root is None:
            print("python -m nnilc_opt.docs_gen record: needs a source checkout (writes docs/runs/)", file=sys.stderr)
            return 2
        doc = record(argv[1])
        path = root / "docs" / "runs" / f"{argv[1]}.json"
        path.parent.mkdir(exist_ok=True)
        path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        print(path)
        return 0
    print(_USAGE, file=sys.stderr)
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
