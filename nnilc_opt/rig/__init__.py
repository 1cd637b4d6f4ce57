"""The real rig: what the toolkit does with measured trials (the log formats themselves are :mod:`nnilc_opt.io`).

* :mod:`nnilc_opt.rig.session_io` — the real-rig session path: log checks against the configuration and
  the issued signal, the next learned signal as CSV + sidecar (``nnilc-opt session`` / ``replay``).
* :mod:`nnilc_opt.rig.next_trial` — a simulated campaign as a campaign log.
* :mod:`nnilc_opt.rig.serial` — the serial protocol, the firmware emulator and the campaign runner.
* :mod:`nnilc_opt.rig.replay` — closed-loop replay of the EMPS-type cascaded controller
  on a rigid body with friction.
* :mod:`nnilc_opt.rig.identify` — IDIM-LS identification and closed-loop validation.
"""

from nnilc_opt.io import (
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
