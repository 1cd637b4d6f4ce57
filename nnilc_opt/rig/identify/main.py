"""The command-line side of identification: load a log, identify, print or return the summary; the EMPS rig parameters."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from nnilc_opt.errors import ConfigError
from nnilc_opt import io as _lf

from ...jsonout import dumps
from .idim import identify
from .options import IdentificationOptions, IdentificationResult

__all__ = ["emps_rig_parameters", "load_log", "identify_main"]


def emps_rig_parameters(result: IdentificationResult) -> dict[str, Any]:
    """What a rig preset needs, in SI units (positions in m).

    Returns
    -------
    dict
        ``M_kg``, ``C_Ns_per_m`` (= Fv), ``Ks_N_per_m`` (= 0: no spring),
        ``gtau_N_per_V``, ``Fc_N``, ``offset_N``, ``kp_per_s``,
        ``kv_V_s_per_m``, ``u_min_V``, ``u_max_V``, ``ts_s``, the friction
        model, plus ``Fv_pos/neg``, ``Fc_pos/neg`` or ``Fs_N``, ``vs_m_per_s``
        when identified. For a model in mm multiply forces per mm by 1e-3
        (``C`` in N·s/mm = ``C_Ns_per_m * 1e-3``).
    """
    if not isinstance(result, IdentificationResult):
        raise ConfigError(f"result is {type(result).__name__}, expected IdentificationResult")
    out: dict[str, Any] = {
        "M_kg": result.M_kg,
        "C_Ns_per_m": result.Fv_Ns_per_m,
        "Ks_N_per_m": 0.0,
        "gtau_N_per_V": result.controller["gtau"],
        "Fc_N": result.Fc_N,
        "offset_N": result.offset_N,
        "kp_per_s": result.controller["kp"],
        "kv_V_s_per_m": result.controller["kv"],
        "u_min_V": result.command_limits[0],
        "u_max_V": result.command_limits[1],
        "ts_s": result.ts,
        "friction": result.friction,
        "position_unit": "m",
    }
    if result.friction == "asymmetric":
        out.update(Fv_pos_Ns_per_m=result.Fv_pos_Ns_per_m, Fv_neg_Ns_per_m=result.Fv_neg_Ns_per_m,
                   Fc_pos_N=result.Fc_pos_N, Fc_neg_N=result.Fc_neg_N)
    if result.friction == "stribeck":
        out.update(Fs_N=result.Fs_N, vs_m_per_s=result.vs_m_per_s,
                   stribeck_exponent=result.options.stribeck_exponent)
    return out


def load_log(path: str | Path, map_path: str | Path | None = None) -> _lf.CampaignLog:
    """Every trial of a log (partial ones included): :func:`nnilc_opt.io.load.load_log`."""
    from nnilc_opt.io.load import load_log as _load

    return _load(path, map_path, include_partial=True)


def identify_main(
    log_path: str | Path,
    map_path: str | Path | None,
    json_out: bool,
    validate_path: str | Path | None = None,
    validate_map: str | Path | None = None,
    options: IdentificationOptions | None = None,
) -> dict[str, Any]:
    """CLI body of ``nnilc-opt identify``: load, identify, print, return the JSON dict.

    ``.mat`` and foreign CSV logs go through :func:`~nnilc_opt.io.import_mat`
    / :func:`~nnilc_opt.io.import_csv` with the MAP file, so the
    same validation applies as for HDF5 logs. Prints JSON (``json_out``) or
    a short text summary to stdout.
    """
    campaign = load_log(log_path, map_path)
    validation = None
    if validate_path is not None:
        validation = load_log(validate_path, validate_map)
    result = identify(campaign, options, validate=validation)
    out = result.to_json_dict()
    out["log"] = str(log_path)
    out["import_warnings"] = list(campaign.import_warnings) + (
        list(validation.import_warnings) if validation is not None else [])
    out["trials_detected"] = {
        "complete": [tr.index for tr in campaign.trials if tr.complete],
        "partial": [{"index": tr.index, "samples": tr.n_samples} for tr in campaign.trials if not tr.complete],
        "split": campaign.attrs.get("split"),
    }
    if json_out:
        print(dumps(out, indent=2, sort_keys=False))
    else:
        print(_summary(out))
    return out


def _summary(d: Mapping[str, Any]) -> str:
    lines = [
        f"log: {d['log']}",
        f"trials used: {d['trial_indices']} ({d['trials']} complete); partial trials in the log: "
        f"{[p['index'] for p in d['trials_detected']['partial']]}",
        f"friction model: {d['friction']}",
        f"  M      = {d['M_kg']:.4f} kg",
        f"  Fv     = {d['Fv_Ns_per_m']:.4f} N s/m",
        f"  Fc     = {d['Fc_N']:.4f} N",
        f"  offset = {d['offset_N']:.4f} N",
    ]
    for k in ("Fv_pos_Ns_per_m", "Fv_neg_Ns_per_m", "Fc_pos_N", "Fc_neg_N", "Fs_N", "vs_m_per_s"):
        if k in d:
            lines.append(f"  {k} = {d[k]:.6g}")
    lines += [
        f"IDIM relative error: {100 * d['idim_rel_err']:.3f} %, residual std {d['residual_std_N']:.4f} N, "
        f"cond {d['condition_number']:.2f}",
        f"closed-loop simulation: position fit {100 * d['position_fit_rel']:.5f} %, "
        f"error-trace fit {100 * d['error_trace_fit_rel']:.3f} %",
        f"tracking error rms: measured {d['tracking_error_rms_mm']:.4f} mm, simulated "
        f"{d['tracking_error_rms_mm_sim']:.4f} mm",
    ]
    if d.get("tracking_error_spread_rms_mm") is not None:
        lines.append(f"trial-to-trial error spread rms: {d['tracking_error_spread_rms_mm']:.5f} mm")
    if d.get("known_inputs"):
        lines.append(f"known inputs inside the command (replayed, not added to the force): {d['known_inputs']}")
    if d.get("disturbances"):
        lines.append(f"known disturbances added to the force: {d['disturbances']}")
    if "validation" in d:
        v = d["validation"]
        lines.append(f"validation: position fit {100 * v['position_fit_rel']:.5f} %, error-trace fit "
                     f"{100 * v['error_trace_fit_rel']:.3f} % (trials {v['trial_indices']})")
    lines += [f"warning: {w}" for w in [*d.get("import_warnings", []), *d.get("warnings", [])]]
    return "\n".join(lines)
