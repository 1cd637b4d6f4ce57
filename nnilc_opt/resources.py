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

__all__ = ["DATA_DIR_ENV", "checkout_root", "data_dir", "data_file", "example_path", "example_names"]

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


if __name__ == "__main__":  # ``python -m nnilc_opt.resources``: where the examples and the data are
    print(f"examples: {_examples_dir()}")
    print(f"data:     {data_dir()} ({DATA_DIR_ENV}={os.environ.get(DATA_DIR_ENV, '')!r})")
