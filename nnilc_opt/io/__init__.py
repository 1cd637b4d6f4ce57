"""Campaign logs on disk and in memory: the one format rig and simulator share, and the readers of the
formats labs have (``docs/log-format.md``).

* :mod:`~nnilc_opt.io.campaign` — :class:`TrialLog`, :class:`CampaignLog` (frozen, validated) and the checksum.
* :mod:`~nnilc_opt.io.hdf5` — the lossless HDF5 campaign log (``nnilc-rig-log``), atomic writes.
* :mod:`~nnilc_opt.io.csvlog` — the toolkit's self-describing CSV, and foreign CSV through a MAP file.
* :mod:`~nnilc_opt.io.mapped` — MATLAB ``.mat`` import and the mapped import it shares with foreign CSV.
* :mod:`~nnilc_opt.io.mapfile` — MAP files: roles, units, safe channel expressions, period detection.
* :mod:`~nnilc_opt.io.load` — :func:`load_log`: one entry point for any of them, with trial selection.

Every malformed input raises :class:`~nnilc_opt.errors.LogFormatError` naming the file, the trial and the field.
"""

from .campaign import (CSV_MAGIC, FORMAT_NAME, FORMAT_VERSION, POSITION_UNITS, REQUIRED_CHANNELS, SUPPORTED_VERSIONS,
                       TIME_RTOL, CampaignLog, TrialLog, content_digest)
from .csvlog import export_csv, import_csv
from .hdf5 import read_campaign, write_campaign
from .load import load_log, log_kind, parse_trial_spec, requires_map, select_trials, summary_line
from .mapped import import_mat

__all__ = ["CSV_MAGIC", "FORMAT_NAME", "FORMAT_VERSION", "POSITION_UNITS", "REQUIRED_CHANNELS", "SUPPORTED_VERSIONS",
           "TIME_RTOL", "CampaignLog", "TrialLog", "content_digest", "export_csv", "import_csv", "read_campaign",
           "write_campaign", "import_mat", "load_log", "log_kind", "parse_trial_spec", "requires_map", "select_trials",
           "summary_line"]
