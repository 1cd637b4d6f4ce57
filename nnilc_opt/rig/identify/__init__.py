"""Identification from a campaign log: IDIM least squares and its closed-loop check by replay.

* :mod:`~nnilc_opt.rig.identify.options` — :class:`IdentificationOptions`, :class:`IdentificationResult`;
* :mod:`~nnilc_opt.rig.identify.segments` — the log as filtered segments (input channels, drive force);
* :mod:`~nnilc_opt.rig.identify.idim` — the inverse dynamic identification model, least squares
  (:func:`identify`);
* :mod:`~nnilc_opt.rig.identify.fit` — the identified body replayed in closed loop with the logged
  controller on the stick-slip simulator, and its fit to the measurement (:func:`closed_loop_fits`,
  :func:`simulate_campaign`);
* :mod:`~nnilc_opt.rig.identify.main` — ``nnilc-opt identify`` (:func:`identify_main`) and
  :func:`emps_rig_parameters`;
* :mod:`~nnilc_opt.rig.identify.loop` — the common lab loop: any known controller, series dynamics
  and delay, IDIM-LS + IDIM-IV with confidence intervals (:func:`identify_loop`,
  :class:`LoopIdentification`, the ``[rig]`` table);
* :mod:`~nnilc_opt.rig.identify.frf` — the plant's frequency response from a periodic (multisine)
  trial (:class:`FrequencyResponse`).
"""

from .fit import closed_loop_fits, simulate_campaign
from .frf import FrequencyResponse
from .idim import identify
from .loop import LoopIdentification, LoopTrial, identify_loop
from .main import emps_rig_parameters, identify_main, load_log
from .options import EMPS_BANDWIDTH_HZ, IdentificationOptions, IdentificationResult

__all__ = [
    "IdentificationOptions",
    "IdentificationResult",
    "identify",
    "simulate_campaign",
    "closed_loop_fits",
    "emps_rig_parameters",
    "identify_main",
    "identify_loop",
    "LoopIdentification",
    "LoopTrial",
    "FrequencyResponse",
]
