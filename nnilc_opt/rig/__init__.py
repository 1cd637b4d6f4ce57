"""Rig tooling: campaign logs, their validation, identification and replay.

* :mod:`nnilc_opt.rig.logformat` — the HDF5 campaign log, CSV/MAT import and export.
* :mod:`nnilc_opt.rig.mapfile` — MAP files, safe channel expressions, period detection.
* :mod:`nnilc_opt.rig.replay` — closed-loop replay of the EMPS-type cascaded controller
  on a rigid body with friction.
* :mod:`nnilc_opt.rig.identify` — IDIM-LS identification and closed-loop validation.
"""

from nnilc_opt.rig.logformat import (
    FORMAT_VERSION,
    CampaignLog,
    TrialLog,
    export_csv,
    import_csv,
    import_mat,
    read_campaign,
    write_campaign,
)

__all__ = [
    "FORMAT_VERSION",
    "CampaignLog",
    "TrialLog",
    "export_csv",
    "import_csv",
    "import_mat",
    "read_campaign",
    "write_campaign",
]
