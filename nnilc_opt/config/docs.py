"""The key tables of ``docs/config.md``, rendered from the schema.

The page keeps its prose (validation rules, examples, notes); each key table sits between markers

.. code-block:: markdown

    <!-- generated: rig -->
    | key | type | default | meaning |
    ...
    <!-- end generated -->

and :func:`update_page` rewrites what is between them from the tables of
:mod:`nnilc_opt.config.tables` (and the tables other packages declare with
:func:`~nnilc_opt.config.schema.register_table`). ``python -m nnilc_opt.docs_gen config
docs/config.md --write`` regenerates the page; ``tests/test_docs.py`` fails when it drifts.
"""

from __future__ import annotations

import importlib
import re
from typing import Callable

from ..errors import ConfigError
from .schema import Table, md_cell, registered_tables
from .tables import FILTER, LAWS, Q_TABLES, RIG, SEEDING, SEGMENT, STABILITY, TASK, TOP, VARIANT

__all__ = ["PROVIDERS", "schema_tables", "law_markdown", "q_markdown", "generated_tables", "update_page",
           "drifted_tables"]

#: Modules that declare their own table with :func:`~nnilc_opt.config.schema.register_table` (imported
#: before rendering; a module that cannot be imported declares nothing).
PROVIDERS = ("nnilc_opt.nn.workflow", "nnilc_opt.sweep.spec")

_MARK = re.compile(r"(<!-- generated: ([\w.-]+) -->\n)(.*?)(<!-- end generated -->)", re.S)


def law_markdown() -> str:
    """One table of every law of :data:`~nnilc_opt.config.tables.LAWS`: ``type | key | type and range | default | meaning``."""
    lines = ["| `type` | key | type and range | default | meaning |", "|---|---|---|---|---|"]
    for name, entry in LAWS.items():
        for i, (key, typ, default, meaning) in enumerate(entry.table.rows()):
            first = f"`{name}`" if i == 0 else ""
            lines.append("| " + " | ".join([first, *(md_cell(c) for c in (key, typ, default, meaning))]) + " |")
    return "\n".join(lines)


def q_markdown() -> str:
    """One table of the Q-filter types of :data:`~nnilc_opt.config.tables.Q_TABLES` (the table's ``doc`` follows its type)."""
    lines = ["| `type` | key | type and range | default | meaning |", "|---|---|---|---|---|"]
    for name, table in Q_TABLES.items():
        label = f'`"{name}"`' + (f" ({table.doc})" if table.doc else "")
        rows = table.rows() or [("—", "", "", "")]
        for i, row in enumerate(rows):
            lines.append("| " + " | ".join([label if i == 0 else "", *(md_cell(c) for c in row)]) + " |")
    return "\n".join(lines)


def schema_tables() -> list[Table]:
    """Every table of the schema: the configuration package's (laws and Q-filters included; sub-tables are
    reached through :meth:`~nnilc_opt.config.schema.Table.all_names`) and the registered ones."""
    _providers()
    own = [TOP, RIG, TASK, SEGMENT, FILTER, VARIANT, SEEDING, STABILITY]
    return own + [e.table for e in LAWS.values()] + list(Q_TABLES.values()) + list(registered_tables().values())


def _providers() -> None:
    for mod in PROVIDERS:
        try:
            importlib.import_module(mod)
        except ImportError:  # pragma: no cover - an optional package missing
            pass


def generated_tables() -> dict[str, Callable[[], str]]:
    """Marker name -> the function rendering its Markdown table."""
    own: dict[str, Table] = {"top": TOP, "rig": RIG, "task": TASK, "filter": FILTER, "variants": VARIANT,
                             "seeding": SEEDING, "stability": STABILITY}
    out: dict[str, Callable[[], str]] = {name: t.markdown for name, t in own.items()}
    out["laws"] = law_markdown
    out["q"] = q_markdown
    _providers()
    for name, t in registered_tables().items():
        out.setdefault(name, t.markdown)
    return out


def update_page(text: str) -> str:
    """``text`` with every generated table rewritten from the schema.

    Raises
    ------
    ConfigError
        A marker names no table of the schema.
    """
    tables = generated_tables()

    def repl(m: re.Match) -> str:
        name = m.group(2)
        if name not in tables:
            raise ConfigError(f"docs/config.md: the marker 'generated: {name}' names no table; expected one of "
                              f"{sorted(tables)}")
        return f"{m.group(1)}{tables[name]()}\n{m.group(4)}"

    return _MARK.sub(repl, text)


def drifted_tables(text: str) -> list[str]:
    """The marker names whose table in ``text`` differs from the schema's."""
    new = dict((m.group(2), m.group(3)) for m in _MARK.finditer(update_page(text)))
    return [m.group(2) for m in _MARK.finditer(text) if new.get(m.group(2)) != m.group(3)]
