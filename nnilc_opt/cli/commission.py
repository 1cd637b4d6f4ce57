"""``nnilc-opt commission``: logs of fixed-controller trials -> a GO configuration and its first learned signal."""

from __future__ import annotations

from ..jsonout import dumps


def _cmd_commission(args) -> int:
    from ..commission import CommissionSettings, commission
    from .check import EXIT_GO, EXIT_NO_GO

    st = CommissionSettings(ci_factor=args.ci_factor, max_delay=args.max_delay, gain_bound=args.gain_bound,
                            friction=args.friction, grid_points=args.grid_points)
    res = commission(args.logs, args.config, args.out, map_path=args.map, settings=st, force=args.force)
    if args.json:
        print(dumps(res.to_json_dict(), indent=2))
    else:
        print(f"{'GO' if res.go else 'NO-GO'}: {len(res.candidates)} law setting(s) checked; report: "
              f"{res.files.get('report')}")
        if res.go:
            print(f"  configuration: {res.files['config']} (law {res.law})")
            print(f"  first learned signal: {res.files['next_signal']} (session {res.files['session']})")
        for a in res.advice:
            print(f"  no-go: {a}")
    return EXIT_GO if res.go else EXIT_NO_GO


def register(sub) -> None:
    """Add ``commission``."""
    p = sub.add_parser("commission", help="identify -> model -> check -> the most aggressive GO law settings -> "
                                          "a GO configuration, the first learned signal and a report",
                       description="Exit status: 0 GO (DIR/commissioned.toml and DIR/next.csv written), 3 NO-GO "
                                   "(no setting passes: DIR/report.md says why), 2 bad input.")
    p.add_argument("logs", nargs="+", metavar="LOG", help="logs of fixed-controller trials (u = 0)")
    p.add_argument("--config", required=True, metavar="BASE",
                   help="the base configuration: [rig] (ts, controller, series dynamics, gain), [task], [law]")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="folder written: commissioned.toml, identified.toml, next.csv (+ sidecar), session/, trial0.h5, "
                        "report.md, commission.json and figures")
    p.add_argument("--map", default=None, help="MAP.toml for .mat or CSV logs")
    p.add_argument("--friction", default=None, choices=("none", "coulomb", "static", "stribeck", "offset"),
                   help="friction model identified (default static: Coulomb + offset)")
    p.add_argument("--ci-factor", type=float, default=2.0,
                   help="relative bound of the uncertainty set = this x the 95%% half-width (default 2)")
    p.add_argument("--gain-bound", type=float, default=None, help="relative bound of the gain (default: BASE's or 0.1)")
    p.add_argument("--max-delay", type=int, default=None, help="unmodelled delay, samples (default: BASE's or 1)")
    p.add_argument("--grid-points", type=int, default=3, help="grid points per uncertain parameter (2-11)")
    p.add_argument("--force", action="store_true", help="replace the session state of an earlier commission in DIR")
    p.add_argument("--json", action="store_true", help="print the result as JSON (commission.json's content)")
    p.set_defaults(func=_cmd_commission)
