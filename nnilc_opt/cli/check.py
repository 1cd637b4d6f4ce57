"""``nnilc-opt check``: the stability check of a configured loop, and :func:`check_config` behind it."""

from __future__ import annotations

from ..jsonout import dumps
from ..stability.checker import check_config  # noqa: F401  (re-exported: nnilc_opt.cli.check.check_config)

#: Exit status of ``check`` (and ``commission``) when every condition holds.
EXIT_GO = 0
#: Exit status on bad input (every :class:`~nnilc_opt.errors.NnilcError`; ``nnilc_opt.cli.main``).
EXIT_BAD_INPUT = 2
#: Exit status when the check runs and a condition fails (NO-GO).
EXIT_NO_GO = 3


def _check_text(report) -> str:
    """The human-readable summary of ``nnilc-opt check``: go/no-go first, then nominal, robust and noise lines."""
    lf = report.lifted
    head = "GO" if report.go else "NO-GO"
    lines = [f"{head}: {report.law}, N = {report.N}, {report.architecture}; verdict ({report.verdict_scope}): "
             f"{report.verdict}"]
    lines.append(f"  nominal: {report.nominal_verdict}: {report.nominal_reason}; sup|Q(1 - LG)| = "
                 f"{report.frequency_sup:.4g} at {report.worst_frequency_hz:.4g} Hz")
    rb = report.robust
    if rb is not None:
        wp = rb.worst_parameters
        lines.append(f"  robust ({rb.n_members} members): {rb.verdict}: {rb.verdict_reason}")
        if wp:
            # rigid body: M, C, Ks, gain (absolute values); tf/ss plant: gain and poles as factors; + poles of a
            # continuous series filter
            factor = "M" not in wp
            shown = [f"{k} ×{wp[k]:.4g} ({wp['d' + k]:+.0%})" if factor or k == "poles" else
                     f"{k} = {wp[k]:.4g} ({wp['d' + k]:+.0%})"
                     for k in ("M", "C", "Ks", "gain", "poles") if k in wp and "d" + k in wp]
            lines.append(f"    worst member: {', '.join(shown)}, delay {wp['delay']}: ||T|| = "
                         f"{rb.worst_lifted_norm:.4g}; worst sup|Q(1 - LG)| = {rb.worst_frequency_sup:.4g} at "
                         f"{rb.worst_frequency_hz:.4g} Hz")
        if rb.unstable_members:
            lines.append(f"    {rb.unstable_members} members have an unstable feedback loop")
        if rb.beta_name:
            bm = "none" if rb.beta_max is None else f"{rb.beta_max:.4g}"
            lines.append(f"    largest safe {rb.beta_name} over the set: {bm} (configured {rb.beta:.4g})")
        if rb.q_cutoff_family:
            qm = "none >= 1 Hz" if rb.q_cutoff_max_hz is None else f"<= {rb.q_cutoff_max_hz:.4g} Hz"
            cfg_q = "no Q" if rb.q_cutoff_hz is None else f"{rb.q_cutoff_hz:.4g} Hz"
            lines.append(f"    safe Q cut-off ({rb.q_cutoff_family}) at the configured {rb.beta_name or 'gain'}: {qm} "
                         f"(configured {cfg_q})")
    nz = report.noise
    if nz is not None:
        lo, hi = nz.v_limits
        unsettled = nz.reference_given and not nz.fixed_point_converged and not report.go
        # the percentile is of the noise around the noise-free converged command: none when that diverges
        p999 = "— (no converged command)" if unsettled else f"{nz.command_p999_V:.3g} V"
        lines.append(f"  noise ({nz.variance_mm2 ** 0.5 * 1e3:.3g} um rms incl. quantization, "
                     f"{'in the loop' if nz.in_loop else 'measurement only'}): {nz.verdict}: converged error floor "
                     f"{nz.error_floor_mse_mm2:.3g} mm² (feedback alone {nz.feedback_floor_mse_mm2:.3g}), command noise "
                     f"std {nz.command_std_V:.3g} V, 99.9th percentile |v| {p999} in [{lo:g}, {hi:g}] V")
        if unsettled:
            lines.append(f"    with the task's reference: the noise-free iteration does not settle in "
                         f"{nz.fixed_point_iterations} trials (the loop is not convergent): no converged error or command")
        elif nz.reference_given:
            lines.append(f"    with the task's reference: MSE {nz.mse_e0_mm2:.3g} mm² (feedback) -> "
                         f"{nz.mse_total_mm2:.3g} mm² converged ({nz.mse_converged_mm2:.3g} noise-free + floor); "
                         f"largest noise-free |v| {nz.v_det_max_V:.3g} V")
    cg = report.constrained
    if cg is not None:
        lines.append(f"  constrained: {'ok' if cg.ok else 'NO-GO'}: {cg.verdict}")
    for r in report.go_reasons:
        lines.append(f"  no-go: {r}")
    for h in report.hints:
        lines.append(f"  hint: {h}")
    return "\n".join(lines)


def _cmd_check(args) -> int:
    from ..config import load_config

    cfg = load_config(args.config)
    if args.plot:
        from pathlib import Path

        from ..outputs import Output, check_outputs, config_inputs

        check_outputs([Output(Path(args.plot) / f"stability_{n}.png", "figure", "--plot")
                       for n in ("bode", "nyquist", "singular_values", "robust")], config_inputs(cfg))
    report = check_config(cfg, variant=args.variant, N=args.N, robust=not args.no_robust)
    doc = report.to_json_dict()
    if args.plot:
        from ..stability import plot_report

        doc["plots"] = [str(p) for p in plot_report(report, args.plot)]
    if args.json:
        print(dumps(doc, indent=2))
    else:
        print(_check_text(report))
    return EXIT_GO if report.go else EXIT_NO_GO


def register(sub) -> None:
    """Add ``check``."""
    from .types import horizon

    p = sub.add_parser("check", help="stability check of a configured loop (lifted, frequency, robust)",
                       description="Exit status: 0 GO, 3 NO-GO (a condition fails: the output says which), "
                                   "2 bad input or arguments.")
    p.add_argument("config")
    p.add_argument("--json", action="store_true")
    p.add_argument("--plot", default=None, metavar="DIR")
    p.add_argument("--variant", default=None)
    p.add_argument("--N", type=horizon, default=None,
                   help="horizon of the lifted check, samples (default: the task's trial length, or stability.N, or 6000)")
    p.add_argument("--no-robust", action="store_true")
    p.set_defaults(func=_cmd_check)
