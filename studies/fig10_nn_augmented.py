"""Paper Fig. 10: does NN seeding cut the error at reference changes and speed up convergence?

Question: the reference changes 0.6 -> 0.7 -> 0.8 Hz every 10 trials. Conventional ILC keeps the
last learned signal; NN-augmented ILC starts each new reference from u_l(r) + NN(r) (paper Eq. 9), the
network (8-16-8 ReLU, Adam, MSE, 100 epochs, batch 128) trained on converged efforts of 30 references
(0.5-0.9 Hz, 20 mm; 0.6/0.7/0.8 Hz are not among them). For plant inversion and constrained NOILC:
is the first-trial MSE after each change at least 5x lower with the network, and does it reach the
conventional run's 10th-trial MSE in fewer trials? Ablation: the linear part u_l alone. Also on
references of another amplitude and frequency (0.65/0.75/0.85 Hz, 15 mm), unseen in training.
Expected answer (paper): yes; the network, not the linear part, carries the gain.
"""

from pathlib import Path


from nnilc_opt.loop import Schedule
from nnilc_opt.metrics import first_after_changes, trials_to_threshold
from nnilc_opt.nn.workflow import build_seeders, parse_nn
from nnilc_opt.plotting import plot_mse
from nnilc_opt.run import run_variant
from nnilc_opt.signals import Reference

from ._nn import effort_model, fig10_config

CLAIM = ("NN-augmented ILC: the initial MSE upon reference changes is significantly lower than with "
         "conventional ILC, and convergence is achieved more rapidly (0.6 -> 0.7 -> 0.8 Hz every 10 trials).")


def _evaluate(cfg, seeders, n):
    res = {v.name: run_variant(cfg, v, seeder=seeders.get(v.name)) for v in cfg.variants}
    series = {k: c.series("mse_mm2") for k, c in res.items()}
    changes = [n * i for i in range(1, len(cfg.schedule.segments))]
    rows, verdict = {}, True
    for law in ("pi", "cnoilc"):
        conv, lin, nn = series[f"{law}-conventional"], series[f"{law}-linear"], series[f"{law}-nn"]
        fc, fl, fn = (first_after_changes(x, changes) for x in (conv, lin, nn))
        speed = []
        for c in changes:
            target = conv[c + n - 1]  # the conventional run's n-th trial on this reference
            speed.append((trials_to_threshold(nn[c:c + n], target), n - 1))
        ratio_conv = [a / b for a, b in zip(fc, fn)]
        ratio_lin = [a / b for a, b in zip(fl, fn)]
        faster = all(t is not None and t < ref for t, ref in speed)
        ok = min(ratio_conv) >= 5 and min(ratio_lin) >= 5 and faster
        verdict &= ok
        rows[law] = {"first_trial_mse_conventional": fc, "first_trial_mse_linear": fl, "first_trial_mse_nn": fn,
                     "ratio_conventional_over_nn": ratio_conv, "ratio_linear_over_nn": ratio_lin,
                     "nn_trials_to_conventional_final": [t for t, _ in speed], "conventional_trials": n - 1,
                     "max_abs_command_V_nn": max(res[f"{law}-nn"].series("max_abs_command_V")),
                     "max_abs_command_V_conventional": max(res[f"{law}-conventional"].series("max_abs_command_V")),
                     "ok": bool(ok)}
    return res, series, changes, rows, bool(verdict)


def main(out: Path, quick: bool = False, cache=None) -> dict:
    n, dur = (4, 3.0) if quick else (10, 6.0)
    quick_schedule = Schedule(tuple((Reference(frequency_hz=f, duration_s=dur), n) for f in (0.6, 0.7, 0.8)))
    cfg = fig10_config(quick, quick_schedule if quick else None)
    spec = parse_nn(cfg)
    model, info = effort_model(cfg, spec, cache)
    seeders = build_seeders(cfg, model)
    res, series, changes, rows, ok_main = _evaluate(cfg, seeders, n)
    fig = plot_mse(series, Path(out) / "fig10_nn_augmented.png", changes=changes,
                   title="Fig. 10: conventional vs NN-augmented ILC (0.6 -> 0.7 -> 0.8 Hz)")
    # unseen references: other frequencies and another amplitude
    cfg_u = cfg.with_(schedule=Schedule(tuple((Reference(frequency_hz=f, amplitude_mm=15.0, duration_s=dur), n)
                                              for f in (0.65, 0.75, 0.85))))
    seeders_u = build_seeders(cfg_u, model)
    _, series_u, _, rows_u, ok_u = _evaluate(cfg_u, seeders_u, n)
    fig_u = plot_mse(series_u, Path(out) / "fig10_unseen.png", changes=changes,
                     title="NN seeding on unseen references (0.65 -> 0.75 -> 0.85 Hz, 15 mm)")

    def line(tag, rr):
        return "; ".join(
            f"{tag} {law}: first-trial MSE after the changes conventional {', '.join(f'{x:.3g}' for x in r['first_trial_mse_conventional'])}, "
            f"u_l alone {', '.join(f'{x:.3g}' for x in r['first_trial_mse_linear'])}, u_l+NN {', '.join(f'{x:.3g}' for x in r['first_trial_mse_nn'])} mm² "
            f"(>= {min(r['ratio_conventional_over_nn']):.0f}x vs conventional, >= {min(r['ratio_linear_over_nn']):.0f}x vs u_l); "
            f"u_l+NN reaches the conventional {n}th-trial MSE after {r['nn_trials_to_conventional_final']} trials"
            for law, r in rr.items())

    summary = (line("Fig. 10 references (0.6/0.7/0.8 Hz, 20 mm; not among the training frequencies)", rows) + ". "
               + line("Unseen amplitude and frequencies (0.65/0.75/0.85 Hz, 15 mm)", rows_u) + ".")
    metrics = {"variants": {k: c.metrics() for k, c in res.items()}, "per_law": rows, "unseen": rows_u,
               "unseen_mse": series_u, "nn": {k: v for k, v in info.items() if k != "references"},
               "training_references": info.get("references")}
    return {"name": "fig10", "claim": CLAIM, "reproduced": bool(ok_main and ok_u), "summary": summary,
            "figures": [fig.name, fig_u.name], "metrics": metrics,
            "deviations": ["Network trained in torch (the paper used TensorFlow); training data from our simulator's converged plant-inversion efforts."]}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
