"""TOML run configurations: one typed schema, from which parsing, the law registry and ``docs/config.md`` follow.

A configuration describes a task (rig, reference schedule, filter) and one or several *variants*
(an ILC law with its settings, optionally NN seeding) run on the same task. The same files feed
``nnilc-opt run`` and ``nnilc-opt check``.

The package, by concept:

* :mod:`~nnilc_opt.config.values`: the typed getters (``as_int``, ``as_float``, ``as_str``, ``take``,
  ...): one message format for every key;
* :mod:`~nnilc_opt.config.schema`: :class:`Key` and :class:`Table`, the declarative schema, and
  :func:`register_table` for tables other packages read (``[nn]``, ``[sweep]``);
* :mod:`~nnilc_opt.config.tables`: the tables of a run configuration, the size limits and the law
  registry :data:`LAWS` (``type -> LawEntry(cls, table, workspace_bytes_per_sample)``), from which
  :data:`LAW_TYPES` and :data:`LAW_WORKSPACE_BYTES_PER_SAMPLE` follow;
* :mod:`~nnilc_opt.config.build`: Q-filters, laws and rigs from their tables;
* :mod:`~nnilc_opt.config.parse`: :class:`RunConfig`, :func:`parse_config`, :func:`load_config`,
  the memory estimate;
* :mod:`~nnilc_opt.config.docs`: the key tables of ``docs/config.md`` (``python -m nnilc_opt.docs_gen
  config``; ``tests/test_docs.py`` fails when the page drifts from the schema).

Validation is strict and happens before anything is built or allocated:

* types: an integer key takes a TOML integer only (``trials = 20.0`` and
  ``trials = true`` are refused: TOML tells integers and floats apart, so an
  integral float is a typo, not a wish); a number key takes an integer or a
  finite float but never a boolean; a string key takes a string; a boolean key
  takes ``true``/``false`` only;
* ranges: every key's admissible range is named in the message, e.g.
  ``task.trials: expected an integer in [1, 10000], got 2.7 (a float)``;
* size: the trial length is bounded by :data:`N_MAX` samples (derived from
  :data:`MEMORY_BUDGET_BYTES`), the number of trials by :data:`TRIALS_MAX`, and the
  whole run by the memory estimate of :func:`memory_estimate`, checked against
  :data:`MEMORY_BUDGET_BYTES` before any array is allocated.

Every problem raises :class:`~nnilc_opt.errors.ConfigError` (or the settings
type's own :class:`~nnilc_opt.errors.NnilcError`) with the dotted key in the
message; a ``TypeError`` never escapes from the construction of a law.
"""

from __future__ import annotations

from .build import build_controller, build_law, build_plant, build_q, build_rig
from .parse import MemoryEstimate, RunConfig, StabilitySettings, Variant, load_config, memory_estimate, parse_config
from .schema import Key, Table, register_table, registered_tables
from .tables import (FILTER_ORDER_MAX, LAW_TYPES, LAW_WORKSPACE_BYTES_PER_SAMPLE, LAWS, MEMORY_BUDGET_BYTES, N_MAX,
                     SEED_MAX, TRIAL_CHANNELS, TRIALS_MAX, VARIANTS_MAX, LawEntry)
from .values import (as_bool, as_float, as_floats, as_int, as_list, as_str, bad, describe, join, rewrap, take)

__all__ = ["RunConfig", "Variant", "StabilitySettings", "load_config", "parse_config", "build_law", "build_q",
           "build_rig", "build_controller", "build_plant", "memory_estimate", "MemoryEstimate", "MEMORY_BUDGET_BYTES",
           "N_MAX", "TRIALS_MAX",
           "FILTER_ORDER_MAX", "SEED_MAX", "TRIAL_CHANNELS", "VARIANTS_MAX", "LAW_TYPES",
           "LAW_WORKSPACE_BYTES_PER_SAMPLE", "LAWS", "LawEntry", "Key", "Table", "register_table", "registered_tables",
           "as_int", "as_float", "as_str", "as_bool", "as_list", "as_floats", "take", "join", "rewrap", "bad",
           "describe"]
