"""NN seeding against the real EMPS logs: does a model-trained network predict the effort a real trial demands?

Question: an effort network (paper Eq. 9, position and velocity inputs) is trained only on converged
plant-inversion ILC efforts of the *identified* EMPS model (IDIM-LS on DATA_EMPS.mat, exact stick-slip
replay of the benchmark's cascade loop), over a family of bang-bang, triangular and sinusoidal references
that share neither the measured reference's acceleration (+-10 %) nor its cruise speeds (+-5 %). On the
*measured* reference, (1) does its predicted nonlinear effort agree with the effort the real log implies
(the plant-inversion learned signal from the measured error, and the converged effort of ILC run on the
replay model from the measured trial), and where does it differ (reversals, stops, high speed)? (2) Had
its seed been applied, would the first trial's error (predicted from the real trial through the lifted
model and through the replay model) be lower than with no seed and with the linear part alone, over 5
training seeds? (3) On the run with force pulses at the amplifier input (DATA_EMPS_PULSES.mat), how much
of the real error does the seed still remove, and how does ILC behave on that trial-varying disturbance?
Expected answer: the fixed controller's 0.577 mm rms is mostly the *linear* lag of the loop (the
frictionless lifted model predicts 0.563 mm of it), so the linear part does most of the work; the
question for the network is the remaining ~0.015 mm. We expect the seed to bring that down to the
converged-ILC floor of the replay model (~0.006 mm), and the pulses' error (~0.09 mm rms, not
repeating from trial to trial) to stay, slightly amplified by ILC (2/(2-beta) in variance).

What this does not validate: no seeded trial was run on the real rig. The "implied" efforts come from
the real error through models (the lifted linear loop, the identified replay); the predicted first-trial
errors assume that the seed leaves the rest of the real trial unchanged (lifted) or that the replay's
response to the seed is the rig's (replay). See docs/nn.md, "NN seeding against the real EMPS logs".
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from nnilc_opt.atomic import save_figure
from nnilc_opt.nn import LinearPart, converged_efforts
from nnilc_opt.config import load_config
from nnilc_opt.laws.plant_inversion import PlantInversionILC
from nnilc_opt.lifted import LiftedLoop
from nnilc_opt.loop import Schedule, run_campaign
from nnilc_opt.plant import Rig, rig_preset
from nnilc_opt.plotting import plot_mse
from nnilc_opt.resources import data_file, example_path
from nnilc_opt.rig.identify import identify
from nnilc_opt.io.load import load_log
from nnilc_opt.rig.replay import CascadeController, controller_from_log, simulate_loop
from nnilc_opt.sim import RigidBodyFriction
from nnilc_opt.signals import SampledReference, Trial

CLAIM = ("(toolkit claim, not the paper's) An effort network trained only on the identified EMPS model, on "
         "references unlike the measured one, predicts the effort the real EMPS log demands: its seed lowers the "
         "predicted first trial's error on the measured reference below the linear part's, over 5 training seeds.")

#: The measured reference's cruise speeds (mm/s) and acceleration (mm/s^2), kept out of the training family.
MEASURED_SPEEDS_MM_S = (42.1, 82.6, 124.7)
MEASURED_ACC_MM_S2 = 842.4
#: Samples either side of a reversal / stop / the trial start that count as that region.
REGION_HALF_WIDTH = 60
#: Pulses of DATA_EMPS_PULSES.mat: pulses_N = 5 on samples k with (k - 344) mod 1000 < 500 of the record
#: (README of the data), 1.0139 V per unit at the amplifier input (examples/emps_pulses_map.toml).
PULSE_V = 5.0 * 1.0139
PULSE_PERIOD, PULSE_ON, PULSE_FIRST = 1000, 500, 344


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@dataclass(frozen=True, eq=False)
class ReplayPlant:
    """The exact stick-slip replay of the EMPS loop (:func:`nnilc_opt.rig.replay.simulate_loop`) as a loop plant.

    Serial architecture: the learned signal ``u`` (mm) is added to the reference, the controller's command is
    saturated to its limits (+-10 V), the identified body integrates exactly. ``known_V`` is a known input
    added to the controller output (the EMPS pulses), the same array every trial, or a function of the trial
    index ``j = seed - first_seed`` (a trial-varying input). Each trial starts at ``q0_m``/``v0_m_per_s``
    (``None``: at rest at the reference's first sample). No noise: ``seed`` only indexes the trial.
    """

    rig: Rig
    body: RigidBodyFriction
    controller: CascadeController
    q0_m: float | None = None
    v0_m_per_s: float = 0.0
    known_V: np.ndarray | Callable[[int], np.ndarray] | None = None
    first_seed: int = 0

    def run(self, r, u, seed):
        r, u = np.asarray(r, float), np.asarray(u, float)
        w = self.known_V(seed - self.first_seed) if callable(self.known_V) else self.known_V
        q0 = r[0] * 1e-3 if self.q0_m is None else self.q0_m
        s = simulate_loop(self.body, self.controller, (r + u) * 1e-3, q0, self.v0_m_per_s, feedforward_V=w)
        y = s.q_m * 1e3
        c = self.controller
        return Trial(r=r, y=y, y_true=y, u=u, v=s.command_V, v_applied=s.command_V,
                     saturated=(s.command_V >= c.u_max) | (s.command_V <= c.u_min), meta={"plant": "emps-replay"})


def pulse_train(j: int, n: int, trial_length: int) -> np.ndarray:
    """The pulses of trial ``j`` (V): the record's square wave, continued beyond the record."""
    k = j * trial_length + np.arange(n)
    return np.where((k - PULSE_FIRST) % PULSE_PERIOD < PULSE_ON, PULSE_V, 0.0)


def _moves(waypoints, v_max, acc, dwell_s, n, ts):
    """Position (mm) of time-optimal moves through ``waypoints`` (cyclic): trapezoidal velocity, bang-bang acceleration."""
    x, i = float(waypoints[0]), 1
    pos = [x]
    while len(pos) < n:
        tgt = float(waypoints[i % len(waypoints)])
        i += 1
        D = abs(tgt - x)
        if D == 0:
            continue
        vm = min(v_max, np.sqrt(D * acc))
        ta = vm / acc
        tc = (D - vm * ta) / vm
        T = 2 * ta + tc
        t = np.minimum(np.arange(1, int(np.ceil(T / ts)) + 1) * ts, T)
        d = np.where(t < ta, 0.5 * acc * t ** 2, np.where(t < ta + tc, 0.5 * acc * ta ** 2 + vm * (t - ta),
                                                           D - 0.5 * acc * (T - t) ** 2))
        pos.extend(x + np.sign(tgt - x) * d)
        x = tgt
        pos.extend([x] * int(round(dwell_s / ts)))
    return np.asarray(pos[:n])


def _draw_excluding(rng, lo, hi, excluded, rel):
    while True:
        v = rng.uniform(lo, hi)
        if all(abs(v - e) > rel * e for e in excluded):
            return float(v)


def training_family(count: int, n: int, ts: float, seed: int = 0) -> tuple[list[np.ndarray], list[dict]]:
    """References of the EMPS axis (0-250 mm, up to 150 mm/s), all starting at rest at 0 mm, unlike the measured one.

    Shapes cycle through: bang-bang moves with dwells, direct reversals (no dwell), short triangular moves (no
    cruise) and raised-cosine strokes. Speeds and accelerations are drawn with ``seed`` outside +-5 % of the
    measured cruise speeds and +-10 % of its acceleration.
    """
    rng = np.random.default_rng(seed)
    refs, params = [], []
    shapes = ("dwell", "reversal", "triangle", "cosine")
    for i in range(count):
        shape = shapes[i % len(shapes)]
        hi = rng.uniform(40.0, 250.0)
        if shape == "cosine":
            f = rng.uniform(0.1, 0.45)
            f = min(f, 150.0 / (np.pi * hi))  # peak speed pi f hi <= 150 mm/s
            t = np.arange(n) * ts
            refs.append(0.5 * hi * (1 - np.cos(2 * np.pi * f * t)))
            params.append({"shape": shape, "stroke_mm": hi, "frequency_hz": f, "peak_speed_mm_s": np.pi * f * hi})
            continue
        acc = _draw_excluding(rng, 400.0, 1500.0, (MEASURED_ACC_MM_S2,), 0.10)
        v_max = _draw_excluding(rng, 25.0, 150.0, MEASURED_SPEEDS_MM_S, 0.05)
        k = int(rng.integers(1, 4))
        pts = [0.0] + sorted(rng.uniform(5.0, hi, k).tolist())
        if shape == "triangle":  # short strokes that never reach v_max
            pts = [0.0] + sorted(rng.uniform(2.0, max(3.0, min(hi, 0.9 * v_max ** 2 / acc)), k).tolist())
        wp = pts + pts[-2:0:-1]
        dwell = rng.uniform(0.05, 0.3) if shape == "dwell" else 0.0
        refs.append(_moves(wp, v_max, acc, dwell, n, ts))
        params.append({"shape": shape, "waypoints_mm": pts, "v_max_mm_s": v_max, "acc_mm_s2": acc, "dwell_s": dwell})
    return refs, params


def regions(r: np.ndarray, ts: float) -> dict[str, np.ndarray]:
    """Masks of the reference's reversals, stops (|v| < 5 mm/s without reversal), high speed (>= 100 mm/s),
    the trial start (initial state unlike the lifted model's rest) and the rest."""
    v = np.gradient(r, ts)
    n, w = r.size, REGION_HALF_WIDTH
    idx = np.arange(n)
    near = lambda ks: np.any(np.abs(idx[:, None] - np.asarray(ks)[None, :]) <= w, axis=1) if len(ks) else np.zeros(n, bool)
    rev = np.flatnonzero(np.sign(v[1:]) * np.sign(v[:-1]) < 0)
    slow = np.abs(v) < 5.0
    # local minima of |v| below 5 mm/s
    stops = [k for k in np.flatnonzero(slow) if 0 < k < n - 1 and abs(v[k]) <= abs(v[k - 1]) and abs(v[k]) <= abs(v[k + 1])]
    m_start = idx < w
    m_rev = near(rev) & ~m_start
    m_stop = near(stops) & ~m_rev & ~m_start
    m_fast = (np.abs(v) >= 100.0) & ~m_rev & ~m_stop & ~m_start
    return {"start": m_start, "reversal": m_rev, "stop": m_stop, "high_speed": m_fast,
            "other": ~(m_start | m_rev | m_stop | m_fast)}


def _compare(pred: np.ndarray, target: np.ndarray, masks: dict) -> dict:
    d = pred - target
    tot = float(np.sum(d ** 2))
    corr = float(np.corrcoef(pred, target)[0, 1]) if np.std(pred) > 0 else None
    out = {"rel_err": _rms(d) / _rms(target), "corr": corr, "regions": {}}
    for name, m in masks.items():
        out["regions"][name] = {"fraction_of_samples": float(m.mean()), "target_rms": _rms(target[m]),
                                "diff_rms": _rms(d[m]), "share_of_squared_diff": float(np.sum(d[m] ** 2) / tot)}
    return out


def _first_trial(e_meas, G, replay, r, seeds: dict) -> dict:
    """rms of the first trial's error had each seed been applied: lifted ``e - G u``, replay anchored on the real
    trial ``e + (e_rep(u) - e_rep(0))``, pure replay ``e_rep(u)``; and the replay's saturated fraction.
    ``lifted_mm_without_start`` leaves out the first :data:`REGION_HALF_WIDTH` samples."""
    j0 = getattr(replay, "first_seed", 0)
    e_rep0 = replay.run(r, np.zeros_like(r), j0).e
    out = {}
    for name, u in seeds.items():
        tr = replay.run(r, u, j0)
        e_lift = e_meas - G @ u
        out[name] = {"lifted_mm": _rms(e_lift), "lifted_mm_without_start": _rms(e_lift[REGION_HALF_WIDTH:]),
                     "replay_anchored_mm": _rms(e_meas + tr.e - e_rep0),
                     "replay_mm": _rms(tr.e), "saturated_fraction": float(tr.saturated.mean()),
                     "seed_rms_mm": _rms(u)}
    return out


def _stats(xs):
    xs = np.asarray(xs, float)
    return {"mean": float(xs.mean()), "std": float(xs.std(ddof=1)) if xs.size > 1 else 0.0,
            "min": float(xs.min()), "max": float(xs.max()), "values": xs.tolist()}


def _figure(path, t, panels, title):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 2.6 * len(panels)))
    axes = fig.subplots(len(panels), 1, sharex=True)
    for ax, (ylabel, lines) in zip(np.atleast_1d(axes), panels):
        for label, y, style in lines:
            if isinstance(y, tuple):  # band (lo, hi)
                ax.fill_between(t, y[0], y[1], alpha=0.35, lw=0, label=label, **style)
            else:
                ax.plot(t, y, lw=0.8, label=label, **style)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    np.atleast_1d(axes)[0].set_title(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    return Path(path)


def _skip(reason):
    return {"name": "emps_nn", "claim": CLAIM, "reproduced": None, "skipped": reason, "summary": f"skipped: {reason}",
            "figures": [], "metrics": {}, "deviations": []}


def main(out: Path, quick: bool = False, cache=None) -> dict:
    from nnilc_opt import nn

    nn.require_torch()  # MissingExtraError (a one-line skip in reproduce) without torch

    plain_path, reason = data_file("emps", "DATA_EMPS.mat")
    if plain_path is None:
        return _skip(reason)
    pulses_path, reason_p = data_file("emps", "DATA_EMPS_PULSES.mat")
    out = Path(out)
    n_train, n_len, ilc_trials, epochs, nn_seeds, campaign_trials = (
        (4, 2000, 4, 3, (0, 1), 3) if quick else (16, 4000, 7, 20, (0, 1, 2, 3, 4), 10))

    # --- the identified model and the measured trial -------------------------------------------------------
    plain = load_log(plain_path, example_path("emps_map.toml"), include_partial=True)
    ident = identify(plain)
    body = ident.body()
    ctrl = controller_from_log(plain.controller, plain.ts, plain.command_limits)
    rig = rig_preset("emps")  # the same identified body as the law's linear model (docs/identification.md)
    ts = rig.ts
    law = load_config(example_path("emps_ilc.toml")).variants[0].law  # plant inversion, beta 0.8, 70 Hz Q
    q = law.resolved_q(ts)
    tr0 = plain.trials[0]
    r = tr0.channels["reference"]
    y_meas = tr0.channels["measured_output"]
    N = r.size
    e_meas = r - y_meas
    v0 = (y_meas[1] - y_meas[0]) * 1e-3 / ts
    replay = ReplayPlant(rig, body, ctrl, q0_m=y_meas[0] * 1e-3, v0_m_per_s=v0)
    loop = LiftedLoop.from_rig(rig, N)
    e_linear = r - loop.T_yr @ r  # the frictionless lifted loop's error, from rest
    lp = LinearPart(rig, N)
    u_l_raw = lp(r)  # what NNSeeder(mode="linear") applies: no Q
    u_l = q.apply(u_l_raw)

    # --- implied efforts from the real log -----------------------------------------------------------------
    pi1 = PlantInversionILC(beta=1.0, q=law.q)
    U_imp = pi1.update(pi1.prepare(rig, N), np.zeros(N), e_meas).u
    u1 = law.update(law.prepare(rig, N), np.zeros(N), e_meas).u  # the first ILC update from the real trial
    conv = run_campaign(law, rig, replay, Schedule.single(SampledReference(r, ts, "emps-measured"), ilc_trials), u0=u1)
    U_rep = conv.records[-1].u_next
    un_imp, un_rep = U_imp - u_l, U_rep - u_l

    # --- training on the identified model ------------------------------------------------------------------
    refs, ref_params = training_family(n_train, n_len, ts, seed=0)
    train_plant = ReplayPlant(rig, body, ctrl)  # at rest at each reference's start
    efforts = converged_efforts(law, rig, train_plant, [SampledReference(x, ts, f"train{i}") for i, x in enumerate(refs)],
                                trials=ilc_trials)
    lp_tr = LinearPart(rig, n_len)
    targets = [u - q.apply(lp_tr(x)) for u, x in zip(efforts, refs)]
    masks = regions(r, ts)
    # one network per seed, trained in lock-step (nnilc_opt.nn.fit_many: about the cost of one)
    models = nn.fit_many(refs, targets, ts, [nn.NNSettings(epochs=epochs, seed=s) for s in nn_seeds])
    un_nn = [q.apply(m.predict(r, ts)) for m in models]
    seeds = {"no seed": np.zeros(N), "linear part u_l (library, no Q)": u_l_raw, "linear part Q u_l": u_l}
    for s, un in zip(nn_seeds, un_nn):
        seeds[f"Q(u_l + NN) seed {s}"] = u_l + un
    seeds["implied Q G^-1 e (oracle)"] = U_imp
    seeds["replay-converged ILC (oracle)"] = U_rep
    first = _first_trial(e_meas, loop.G, replay, r, seeds)
    nn_keys = [f"Q(u_l + NN) seed {s}" for s in nn_seeds]
    nn_first = {k: _stats([first[n][k] for n in nn_keys])
                for k in ("lifted_mm", "lifted_mm_without_start", "replay_anchored_mm", "replay_mm")}
    cmp_imp = [_compare(un, un_imp, masks) for un in un_nn]
    cmp_rep = [_compare(un, un_rep, masks) for un in un_nn]
    cmp_ul_only = _compare(np.zeros(N), un_imp, masks)  # the linear part alone predicts u_n = 0
    late = ~masks["start"]
    rel_late = [_rms((un - un_imp)[late]) / _rms(un_imp[late]) for un in un_nn]
    sat_at = np.flatnonzero(replay.run(r, seeds[nn_keys[0]], 0).saturated).tolist()

    # --- ILC from the NN seed vs from zero on the replay model ---------------------------------------------
    sched = Schedule.single(SampledReference(r, ts, "emps-measured"), campaign_trials)
    series = {"conventional (u_0 = 0)": run_campaign(law, rig, replay, sched).series("mse_mm2"),
              "u_0 = Q u_l": run_campaign(law, rig, replay, sched, u0=u_l).series("mse_mm2"),
              "u_0 = Q(u_l + NN), seed 0": run_campaign(law, rig, replay, sched, u0=seeds[nn_keys[0]]).series("mse_mm2")}

    # --- the pulses run ------------------------------------------------------------------------------------
    pulses = None
    if pulses_path is not None:
        pl = load_log(pulses_path, example_path("emps_pulses_map.toml"), include_partial=True)
        trp = pl.trials[0]
        rp, yp, wp = trp.channels["reference"], trp.channels["measured_output"], trp.channels["pulses"]
        rule_mismatch = int(sum(np.sum(np.abs(pulse_train(j, t.n_samples, N) - t.channels["pulses"]) > 1e-9)
                                for j, t in enumerate(pl.trials)))
        ep = rp - yp
        rep_p = ReplayPlant(rig, body, ctrl, q0_m=yp[0] * 1e-3, v0_m_per_s=(yp[1] - yp[0]) * 1e-3 / ts, known_V=wp)
        seeds_p = {k: seeds[k] for k in ("no seed", "linear part Q u_l", *nn_keys)}
        Up = pi1.update(pi1.prepare(rig, N), np.zeros(N), ep).u
        seeds_p["implied Q G^-1 e of this trial (oracle)"] = Up
        first_p = _first_trial(ep, loop.G, rep_p, rp, seeds_p)
        nn_first_p = {k: _stats([first_p[n][k] for n in nn_keys]) for k in ("lifted_mm", "replay_anchored_mm")}
        pulse_part = ep - e_meas  # same reference, same rig: what the pulses add to the real error
        vary = replace(rep_p, known_V=lambda j: pulse_train(j, N, N))
        repeat = replace(rep_p, known_V=wp)
        ilc_p = {"no pulses": run_campaign(law, rig, replace(rep_p, known_V=None), sched).series("mse_mm2"),
                 "pulses repeating (trial 0's every trial)": run_campaign(law, rig, repeat, sched).series("mse_mm2"),
                 "pulses trial-varying (the record's wave)": run_campaign(law, rig, vary, sched).series("mse_mm2"),
                 "trial-varying, u_0 = Q(u_l + NN)": run_campaign(law, rig, vary, sched, u0=seeds[nn_keys[0]]).series("mse_mm2")}
        # the pulses' effect on the error, trial by trial (replay, same learned signal): repeating mean + the rest
        u_s0 = seeds[nn_keys[0]]
        e_free = replace(rep_p, known_V=None).run(r, u_s0, 0).e
        p_j = np.vstack([vary.run(r, u_s0, j).e - e_free for j in range(campaign_trials)])
        p_rep, p_var = p_j.mean(axis=0), p_j - p_j.mean(axis=0)
        last = max(1, min(3, campaign_trials // 2))
        floor = {k: float(np.sqrt(np.mean(v[-last:]))) for k, v in ilc_p.items()}
        pulses = {"measured_rms_mm": _rms(ep), "pulse_part_rms_mm": _rms(pulse_part),
                  "replay_error_trace_fit_rel": float(np.linalg.norm(rep_p.run(rp, np.zeros(N), 0).e - ep) / np.linalg.norm(ep)),
                  "pulse_rule_mismatched_samples": rule_mismatch, "first_trial": first_p, "nn_first_trial": nn_first_p,
                  "removed_fraction_of_squared_error_nn_lifted": 1 - nn_first_p["lifted_mm"]["mean"] ** 2 / _rms(ep) ** 2,
                  "ilc_rms_mm": {k: [float(np.sqrt(x)) for x in v] for k, v in ilc_p.items()},
                  "ilc_floor_rms_mm": floor, "ilc_floor_trials": last,
                  "replay_pulse_response_rms_mm": _rms(p_j), "pulse_response_repeating_rms_mm": _rms(p_rep),
                  "pulse_response_trial_varying_rms_mm": _rms(p_var),
                  "measured_rms_amplification": floor["pulses trial-varying (the record's wave)"] / _rms(p_var),
                  "theory_rms_amplification_uncorrelated": float(np.sqrt(2 / (2 - law.beta)))}

    # --- figures -------------------------------------------------------------------------------------------
    t = np.arange(N) * ts
    un_stack = np.vstack(un_nn)
    figs = [_figure(out / "emps_nn.png", t, [
        ("error [mm]", [("measured error r - y (0.577 mm rms)", e_meas, {"color": "0.5"}),
                        ("its nonlinear part: e - (I - T_yr) r", e_meas - e_linear, {"color": "C3"})]),
        ("nonlinear effort [mm]", [("implied by the log: Q G^-1 e - Q u_l", un_imp, {"color": "k"}),
                                   ("replay-converged ILC - Q u_l", un_rep, {"color": "C2", "ls": "--"}),
                                   (f"NN, {len(nn_seeds)} seeds (min-max)", (un_stack.min(0), un_stack.max(0)), {"color": "C0"})]),
        ("predicted 1st-trial error [mm]", [("seed Q u_l (lifted)", e_meas - loop.G @ u_l, {"color": "C1"}),
                                            ("seed Q(u_l + NN), seed 0 (lifted)", e_meas - loop.G @ seeds[nn_keys[0]], {"color": "C0"})]),
    ], "EMPS, measured reference: real error, implied effort, NN prediction")]
    figs.append(plot_mse(series, out / "emps_nn_ilc.png", title="EMPS replay model from the measured initial state: MSE per trial"))
    if pulses is not None:
        figs.append(_figure(out / "emps_nn_pulses.png", t, [
            ("error [mm]", [("pulses run, measured error", ep, {"color": "0.5"}),
                            ("pulse part (pulses run - plain run)", pulse_part, {"color": "C3"})]),
            ("predicted 1st-trial error [mm]", [("seed Q(u_l + NN), seed 0 (lifted)", ep - loop.G @ seeds[nn_keys[0]], {"color": "C0"})]),
        ], "EMPS pulses run (DATA_EMPS_PULSES.mat): what the seed cannot remove"))
        figs.append(plot_mse(ilc_p, out / "emps_nn_pulses_ilc.png", title="ILC on the replay model with the pulses: MSE per trial"))

    # --- verdict and summary -------------------------------------------------------------------------------
    lin = first["linear part Q u_l"]
    ok = all(nn_first[k]["max"] < lin[k] for k in ("lifted_mm", "replay_anchored_mm"))
    ci = cmp_imp
    reg = {name: float(np.mean([c["regions"][name]["share_of_squared_diff"] for c in ci])) for name in masks}
    frac = {name: float(masks[name].mean()) for name in masks}
    rel_reg = {name: float(np.mean([c["regions"][name]["diff_rms"] / c["regions"][name]["target_rms"] for c in ci]))
               for name in masks}
    f = lambda k: f"{nn_first[k]['mean']:.5f} ± {nn_first[k]['std']:.5f}"
    summary = (
        f"Measured trial 0 of DATA_EMPS.mat: {_rms(e_meas):.4f} mm rms; the frictionless lifted loop predicts "
        f"{_rms(e_linear):.4f} mm of it (the nonlinear remainder is {_rms(e_meas - e_linear):.4f} mm rms), so the error is "
        f"mostly the loop's linear lag, not friction. Network trained on {n_train} references x {n_len} samples "
        f"(converged efforts of {ilc_trials} plant-inversion trials on the identified replay model), {epochs} epochs, "
        f"{len(nn_seeds)} seeds. Predicted nonlinear effort vs the one implied by the real log (Q G^-1 e - Q u_l, "
        f"{_rms(un_imp):.4f} mm rms): relative error {np.mean([c['rel_err'] for c in ci]):.3f} "
        f"(seeds {min(c['rel_err'] for c in ci):.3f}-{max(c['rel_err'] for c in ci):.3f}), correlation "
        f"{np.mean([c['corr'] for c in ci]):.4f}; vs the replay-converged ILC effort: relative error "
        f"{np.mean([c['rel_err'] for c in cmp_rep]):.3f} (the two implied efforts differ by {_rms(un_imp - un_rep) / _rms(un_imp):.3f}). "
        f"Without the first {REGION_HALF_WIDTH} samples (the lifted model starts at rest, the real trial at 14 mm/s): "
        f"relative error {np.mean(rel_late):.3f}. By region, share of the squared difference (share of samples) and "
        f"relative error: " + ", ".join(f"{k} {reg[k]:.2f} ({frac[k]:.2f}) {rel_reg[k]:.2f}" for k in masks) + ". "
        f"Predicted first-trial rms error on the measured reference [mm], lifted / replay anchored on the real trial: "
        f"no seed {first['no seed']['lifted_mm']:.4f} / {first['no seed']['replay_anchored_mm']:.4f}; "
        f"linear part Q u_l {lin['lifted_mm']:.4f} / {lin['replay_anchored_mm']:.4f}; "
        f"Q(u_l + NN) {f('lifted_mm')} / {f('replay_anchored_mm')} (mean ± std over {len(nn_seeds)} seeds); "
        f"oracles: implied {first['implied Q G^-1 e (oracle)']['lifted_mm']:.4f} / "
        f"{first['implied Q G^-1 e (oracle)']['replay_anchored_mm']:.4f}, replay-converged ILC "
        f"{first['replay-converged ILC (oracle)']['lifted_mm']:.4f} / {first['replay-converged ILC (oracle)']['replay_anchored_mm']:.4f}. "
        f"Without the first {REGION_HALF_WIDTH} samples (lifted): no seed {first['no seed']['lifted_mm_without_start']:.4f}, "
        f"Q u_l {lin['lifted_mm_without_start']:.4f}, Q(u_l + NN) {f('lifted_mm_without_start')}, implied "
        f"{first['implied Q G^-1 e (oracle)']['lifted_mm_without_start']:.4f}. "
        f"The library's unfiltered linear part (NNSeeder mode 'linear') is {_rms(u_l_raw):.2f} mm rms of Nyquist ringing "
        f"(the EMPS loop's sampling zero at z = -0.9993): on the replay it gives "
        f"{first['linear part u_l (library, no Q)']['replay_mm']:.3f} mm with "
        f"{100 * first['linear part u_l (library, no Q)']['saturated_fraction']:.0f} % of samples at the ±10 V limit, "
        f"worse than no seed, so every seed here is passed through the law's Q. The Q-filtered seeds reach the "
        f"±10 V limit on samples {sat_at} only (their start assumes rest; the real trial starts moving). "
        f"Plant-inversion ILC on the replay model, rms of trials 1, 2 and {campaign_trials} [mm]: "
        + "; ".join(f"{k} {np.sqrt(v[0]):.4f}, {np.sqrt(v[1]):.4f}, {np.sqrt(v[-1]):.4f}" for k, v in series.items()) + ".")
    if pulses is not None:
        P = pulses
        summary += (
            f" Pulses run (trial 0): measured {P['measured_rms_mm']:.4f} mm rms, of which the pulses add "
            f"{P['pulse_part_rms_mm']:.4f} mm rms (pulses run minus plain run, same reference); the NN seed leaves "
            f"{P['nn_first_trial']['lifted_mm']['mean']:.4f} ± {P['nn_first_trial']['lifted_mm']['std']:.4f} mm (lifted), "
            f"{P['nn_first_trial']['replay_anchored_mm']['mean']:.4f} (replay), i.e. it removes "
            f"{100 * P['removed_fraction_of_squared_error_nn_lifted']:.1f} % of the squared error, the repeating part; "
            f"only an oracle that knew this trial's pulses (Q G^-1 e of the pulses trial itself) would leave "
            f"{P['first_trial']['implied Q G^-1 e of this trial (oracle)']['lifted_mm']:.4f} mm (lifted). "
            f"On the replay, the pulses' effect on the error over trials 1-{campaign_trials} is "
            f"{P['replay_pulse_response_rms_mm']:.4f} mm rms: a part common to all trials of "
            f"{P['pulse_response_repeating_rms_mm']:.4f} mm (the pulses' mean force) and a trial-varying part of "
            f"{P['pulse_response_trial_varying_rms_mm']:.4f} mm. ILC floor (rms of the last {last} of {campaign_trials} "
            f"trials) [mm]: " + ", ".join(f"{k} {v:.4f}" for k, v in P["ilc_floor_rms_mm"].items())
            + f": ILC learns the repeating part and leaves the trial-varying part amplified "
            f"{P['measured_rms_amplification']:.2f}x (theory for an uncorrelated part with beta = {law.beta}, Q = 1: "
            f"sqrt(2/(2 - beta)) = {P['theory_rms_amplification_uncorrelated']:.2f}x); the NN seed only skips the "
            f"first trials' transient.")
    else:
        summary += f" Pulses run skipped: {reason_p}."
    deviations = [
        "No seeded trial was run on the real rig: 'implied' efforts and 'predicted first-trial errors' come from the "
        "real error through the lifted linear loop and the identified replay model.",
        "Every seed is Q-filtered (the plant-inversion law's 70 Hz zero-phase Butterworth), Q(u_l + NN), and the "
        "network's targets are u_inf - Q u_l, not the library's u_l + NN and u_inf - u_l (NNSeeder, "
        "train_effort_model): on the EMPS model the unfiltered u_l rings at Nyquist (numbers above).",
        f"{epochs} training epochs instead of the paper's 100 (CPU budget); in development 10 and 30 epochs gave the "
        "same fit (training relative rms 0.312 vs 0.306, measured-reference relative error 0.15 vs 0.16).",
        "Constrained NOILC is not run here: ~4 s per EMPS trial on this machine; the first-trial predictions do not "
        "depend on the law, only the seed does.",
    ]
    metrics = {
        "measured_rms_mm": _rms(e_meas), "linear_model_error_rms_mm": _rms(e_linear),
        "nonlinear_part_rms_mm": _rms(e_meas - e_linear),
        "identification": {"M_kg": ident.M_kg, "Fv_Ns_per_m": ident.Fv_Ns_per_m, "Fc_N": ident.Fc_N,
                           "offset_N": ident.offset_N, "error_trace_fit_rel": ident.error_trace_fit_rel},
        "replay_error_trace_fit_rel_trial0": float(np.linalg.norm(replay.run(r, np.zeros(N), 0).e - e_meas) / np.linalg.norm(e_meas)),
        "implied_un_rms_mm": _rms(un_imp), "replay_converged_un_rms_mm": _rms(un_rep),
        "implied_vs_replay_rel": _rms(un_imp - un_rep) / _rms(un_imp),
        "library_linear_part_rms_mm": _rms(u_l_raw),
        "nn_vs_implied": ci, "nn_vs_replay_converged": cmp_rep, "linear_only_vs_implied": cmp_ul_only,
        "nn_vs_implied_rel_err_without_start": rel_late, "seed_saturated_samples": sat_at,
        "first_trial": first, "nn_first_trial": nn_first,
        "ilc_rms_mm": {k: [float(np.sqrt(x)) for x in v] for k, v in series.items()},
        "training": {"references": ref_params, "samples": n_len, "ilc_trials": ilc_trials, "epochs": epochs,
                     "seeds": list(nn_seeds), "final_rmse_rel": [m.training.final_rmse / _rms(np.concatenate(targets)) for m in models],
                     "target_rms_mm": _rms(np.concatenate(targets))},
        "pulses": pulses if pulses is not None else {"skipped": reason_p},
    }
    return {"name": "emps_nn", "claim": CLAIM, "reproduced": bool(ok), "summary": summary,
            "figures": [p.name for p in figs], "metrics": metrics, "deviations": deviations}


if __name__ == "__main__":
    from ._cli import run_module

    run_module(main)
