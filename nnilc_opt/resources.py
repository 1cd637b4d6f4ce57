"""Where the shipped example configurations and the external data sets are found.

Example configurations (``examples/*.toml`` in the repository) ship inside the wheel as the data
package ``nnilc_opt.examples`` and are read with :mod:`importlib.resources`, so a study finds them
wherever the package is installed. Data that cannot ship (the measured EMPS logs are the benchmark
authors' work, distributed by them) are looked up in a data folder:

1. the environment variable ``NNILC_OPT_DATA_DIR`` if it is set (read when asked, not at import);
2. otherwise, when the package runs from a source checkout, the checkout's ``../shared/data``;
3. otherwise there is none, and the studies that need it are skipped with a one-line reason.

The folder holds one sub-folder per data set, e.g. ``emps/DATA_EMPS.mat`` (see ``docs/install.md``).
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import ConfigError

__all__ = ["DATA_DIR_ENV", "checkout_root", "data_dir", "data_file", "example_path", "example_names",
           "missing_data_hint"]

#: Environment variable naming the folder of external data sets.
DATA_DIR_ENV = "NNILC_OPT_DATA_DIR"


def checkout_root() -> Path | None:
    """The source checkout this package runs from, or ``None`` when it runs from an installed wheel.

    A checkout is recognised by ``pyproject.toml``, ``studies/`` and ``examples/`` beside the
    ``nnilc_opt`` folder.
    """
    root = Path(__file__).resolve().parents[1]
    if (root / "pyproject.toml").is_file() and (root / "studies").is_dir() and (root / "examples").is_dir():
        return root
    return None


def _examples_dir() -> Path:
    from importlib.resources import files

    try:
        res = files("nnilc_opt.examples")
        p = Path(str(res))
        if p.is_dir():
            return p
    except (ModuleNotFoundError, TypeError):  # running from a checkout that is not installed
        pass
    root = checkout_root()
    if root is None:  # pragma: no cover - a broken installation
        raise ConfigError("nnilc_opt.examples: the example configurations are not installed (reinstall nnilc_opt)")
    return root / "examples"


def example_names() -> list[str]:
    """File names of the shipped example configurations, sorted."""
    return sorted(p.name for p in _examples_dir().glob("*.toml"))


def example_path(name: str) -> Path:
    """Path of the shipped example configuration ``name`` (e.g. ``"paper_single_task.toml"``).

    Raises
    ------
    ConfigError
        ``name`` is not one of :func:`example_names`.
    """
    p = _examples_dir() / name
    if not p.is_file():
        raise ConfigError(f"example {name!r}: not a shipped example configuration; expected one of {example_names()}")
    return p


def data_dir() -> Path | None:
    """The folder of external data sets: ``$NNILC_OPT_DATA_DIR``, else a checkout's ``../shared/data``, else ``None``."""
    env = os.environ.get(DATA_DIR_ENV)
    if env:
        return Path(env).expanduser()
    root = checkout_root()
    return None if root is None else root.parent / "shared" / "data"


def data_file(*parts: str) -> tuple[Path | None, str]:
    """Locate ``data_dir()/parts...``; returns ``(path, "")`` or ``(None, one-line reason)``."""
    base = data_dir()
    rel = "/".join(parts)
    if base is None:
        return None, (f"{rel} is not shipped with nnilc_opt (another licence); set {DATA_DIR_ENV} to the folder "
                      f"that holds it (see docs/install.md)")
    p = base.joinpath(*parts)
    if not p.is_file():
        src = f"{DATA_DIR_ENV}={base}" if os.environ.get(DATA_DIR_ENV) else f"default data folder {base}"
        return None, f"{rel} not found under the {src}; set {DATA_DIR_ENV} to the folder that holds it"
    return p, ""


def missing_data_hint(path: str | Path) -> str:
    """A hint to append to "file does not exist" when ``$NNILC_OPT_DATA_DIR`` was meant but is unset.

    ``"$NNILC_OPT_DATA_DIR/emps/DATA_EMPS.mat"`` with the variable unset reads as the absolute path
    ``/emps/DATA_EMPS.mat``. When the variable is unset (or empty) and ``path`` is absolute with a
    first folder that does not exist, the hint names the variable and the library's default data
    folder; otherwise it is ``""`` (a relative path, or one whose first folder exists, is taken as
    meant).
    """
    if os.environ.get(DATA_DIR_ENV):
        return ""
    p = Path(path)
    if not p.is_absolute() or len(p.parts) < 2 or Path(p.parts[0], p.parts[1]).exists():
        return ""
    base = data_dir()
    default = (f"the default data folder here is {str(base)!r}" if base is not None
               else "there is no default data folder outside a checkout")
    return (f"; {DATA_DIR_ENV} is not set, so a path written \"${DATA_DIR_ENV}/...\" starts at '/': set it to "
            f"the folder that holds the data ({default}; see docs/install.md)")


def _main(argv: list[str] | None = None) -> int:
    """``python -m nnilc_opt.resources [--data-dir]``: where the examples and the data are."""
    import argparse
    import sys

    ap = argparse.ArgumentParser(prog="python -m nnilc_opt.resources",
                                 description="print where the shipped examples and the external data are")
    ap.add_argument("--data-dir", action="store_true",
                    help=f"print only the data folder (${DATA_DIR_ENV}, else a checkout's ../shared/data); "
                         "exit 1 with the reason on stderr when there is none")
    args = ap.parse_args(argv)
    if args.data_dir:
        base = data_dir()
        if base is None:
            print(f"python -m nnilc_opt.resources: no data folder: {DATA_DIR_ENV} is not set and nnilc_opt does "
                  f"not run from a checkout (see docs/install.md)", file=sys.stderr)
            return 1
        print(base)
        return 0
    print(f"examples: {_examples_dir()}")
    print(f"data:     {data_dir()} ({DATA_DIR_ENV}={os.environ.get(DATA_DIR_ENV, '')!r})")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
