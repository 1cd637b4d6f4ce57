"""The members table: its columns, the batch parts written as they arrive, their combination.

``DIR/parts/batch-XXXXX.parquet`` holds the rows of batch ``XXXXX`` (members ``XXXXX * batch_size`` on);
each is written to a temporary file and renamed into place (:func:`nnilc_opt.atomic.atomic_path`), so a
part either exists complete or not at all, and a resumed sweep trusts every part it can read.
``DIR/members.parquet`` is the parts combined, rows sorted by member index. The table holds no timing:
it is identical for any number of workers (timings go to ``summary.json``).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

from ..errors import MissingExtraError

__all__ = ["COLUMNS", "schema", "write_part", "read_part", "part_path", "combine_parts", "read_table",
           "canonical_rows", "table_digest"]

#: Fixed columns (name, arrow type name); the parameter columns ``param.KEY`` (float64) follow ``campaign_seed``.
COLUMNS = (
    ("member", "int64"), ("cell", "int64"), ("campaign_seed", "int64"),
    ("status", "string"), ("error", "string"),
    ("check_verdict", "string"), ("check_go", "bool"), ("check_go_reasons", "string"),
    ("check_monotonic", "bool"), ("check_asymptotic", "bool"), ("check_frequency_condition", "bool"),
    ("check_frequency_sup", "float64"), ("check_worst_frequency_hz", "float64"), ("check_lifted_norm", "float64"),
    ("check_lifted_norm_residual", "float64"), ("check_spectral_radius", "float64"), ("check_noise_verdict", "string"),
    ("sim_first_mse_mm2", "float64"), ("sim_final_mse_mm2", "float64"), ("sim_reduction_dB", "float64"),
    ("sim_monotonic", "bool"), ("sim_trials_to_target", "int64"), ("sim_max_requested_command_V", "float64"),
    ("sim_saturated_fraction", "float64"), ("sim_statuses", "string"), ("sim_mse_mm2", "list<float64>"),
    ("agree", "bool"),
)


def _pa():
    try:
        import pyarrow as pa
        import pyarrow.compute  # noqa: F401 - pa.compute
        import pyarrow.parquet as pq
    except ImportError:  # pragma: no cover - the sweep extra is installed with make
        raise MissingExtraError("nnilc-opt sweep needs pyarrow: pip install 'nnilc_opt[sweep]'") from None
    return pa, pq


def schema(param_keys):
    """The arrow schema: :data:`COLUMNS` with ``param.KEY`` columns (sorted keys) after ``campaign_seed``."""
    pa, _ = _pa()
    types = {"int64": pa.int64(), "string": pa.string(), "bool": pa.bool_(), "float64": pa.float64(),
             "list<float64>": pa.list_(pa.float64())}
    cols = [pa.field(n, types[t]) for n, t in COLUMNS[:3]]
    cols += [pa.field(f"param.{k}", pa.float64()) for k in sorted(param_keys)]
    cols += [pa.field(n, types[t]) for n, t in COLUMNS[3:]]
    return pa.schema(cols)


def part_path(out: Path, batch: int) -> Path:
    """``out/parts/batch-XXXXX.parquet``."""
    return Path(out) / "parts" / f"batch-{batch:05d}.parquet"


def _table(rows: list[dict], sch):
    pa, _ = _pa()
    return pa.Table.from_pylist([{f.name: r.get(f.name) for f in sch} for r in rows], schema=sch)


def write_part(out: Path, batch: int, rows: list[dict], sch) -> Path:
    """Write one batch's rows atomically (temporary file, fsync, rename)."""
    from ..atomic import atomic_path

    _, pq = _pa()
    p = part_path(out, batch)
    with atomic_path(p, "--out") as tmp:
        pq.write_table(_table(rows, sch), tmp)
    return p


def read_part(path: Path, sch, members: range):
    """The table of one part if it is readable, has the schema and exactly the members ``members``; else None."""
    _, pq = _pa()
    try:
        t = pq.read_table(path)
    except Exception:  # noqa: BLE001 - any unreadable part is redone
        return None
    if not t.schema.equals(sch) or t.column("member").to_pylist() != list(members):
        return None
    return t


def combine_parts(tables, sch):
    """The parts as one table, rows sorted by member index."""
    pa, _ = _pa()
    if not tables:
        return sch.empty_table()
    t = pa.concat_tables(tables)
    return t.take(pa.compute.sort_indices(t, sort_keys=[("member", "ascending")]))


def read_table(path):
    """``members.parquet`` as an arrow table."""
    _, pq = _pa()
    return pq.read_table(path)


def _canon(x):
    if isinstance(x, float) and not math.isfinite(x):
        return repr(x)
    if isinstance(x, list):
        return [_canon(v) for v in x]
    return x


def canonical_rows(table) -> str:
    """The table as canonical JSON text (rows sorted by member; NaN and inf as text): equal tables, equal text."""
    pa, _ = _pa()
    t = table.take(pa.compute.sort_indices(table, sort_keys=[("member", "ascending")]))
    rows = [{k: _canon(v) for k, v in r.items()} for r in t.to_pylist()]
    return json.dumps({"columns": t.schema.names, "rows": rows}, sort_keys=True)


def table_digest(table) -> str:
    """SHA-256 of :func:`canonical_rows` (recorded in ``summary.json``)."""
    return hashlib.sha256(canonical_rows(table).encode()).hexdigest()
