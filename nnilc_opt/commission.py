r"""Commissioning a lab's own loop: logs of fixed-controller trials -> a GO configuration and its first learned signal.

:func:`commission` (``nnilc-opt commission LOG... --config BASE --out DIR``) runs, in order:

1. **identify** the rigid-body plant and its friction from the logs with the base configuration's
   controller, series dynamics and sampling time (:func:`nnilc_opt.rig.identify.loop.identify_loop`);
2. **model**: the base configuration with the identified ``[rig]`` table;
3. **uncertainty set** sized from the identification's confidence intervals: the relative bound of an
   identified parameter :math:`p` is

   .. math::

       \delta_p = \min\left(\delta_{max}, \max\left(\delta_{min}, c\,\frac{h_{95}(p)}{|\hat p|}\right)\right),

   with :math:`h_{95}` the half-width of its 95 % interval, :math:`c` = ``ci_factor`` (2: twice the
   interval, since the interval assumes the model structure is right), :math:`\delta_{min}` = 5 %,
   :math:`\delta_{max}` = 50 % (a parameter whose interval contains 0, e.g. the spring of a stage
   without one, is not significant and not perturbed); the gain, which the logs cannot separate from the mass, keeps the base
   configuration's bound (10 % without one); the unmodelled delay is the base's ``max_delay`` (1 sample
   without one);
4. **the most aggressive law settings the check certifies** over that set, by law family (plant
   inversion: the largest learning gain :math:`\beta \le 1` below 90 % of the check's largest safe
   :math:`\beta`, the Q cut-off lowered to 80 % of the safe one where no :math:`\beta` passes; NOILC and
   constrained NOILC: the smallest ``wdu`` of a ladder, with ``wu = 0`` and then ``wu = wdu/100``, that is
   GO (the constrained law's limits, margin and slew are the base's: they are facts of the hardware, and the
   check judges the law by its own guarantee within them); PD-type and gradient: the largest of 1, 1/2,
   1/4, 1/10 times the base gains);
5. the **GO configuration** ``DIR/commissioned.toml`` (checked again after it is written);
6. the **first learned signal**, written and checked as ``session`` writes it: ``session init`` on the
   GO configuration, trial 0 run on the identified model by ``session emulate-trial`` (no rig in the
   loop: the model stands in for it), ``session next`` -> ``DIR/next.csv``;
7. a **report** ``DIR/report.md`` with figures.

Where no setting passes, :class:`CommissionResult` ``go`` is False: ``nnilc-opt commission`` exits with
status 3 after writing the report, which says which condition fails on the last candidate and what would
fix it (the check's suggestions).
"""

from __future__ import annotations

import copy
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError
from .validation import real

__all__ = ["CommissionSettings", "Candidate", "CommissionResult", "commission", "uncertainty_from_identification"]

#: The NOILC ``wdu`` ladder (most aggressive first).
WDU_LADDER = (1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0, 100.0)
#: Factors on the base gains of PD-type and gradient ILC (most aggressive first).
GAIN_FACTORS = (1.0, 0.5, 0.25, 0.1)


@dataclass(frozen=True)
class CommissionSettings:
    """How :func:`commission` sizes the uncertainty set and searches the law settings.

    Parameters
    ----------
    ci_factor : float
        :math:`c`: the relative bound is ``ci_factor`` times the relative 95 % half-width (> 0).
    min_bound, max_bound : float
        Clip of every identified parameter's relative bound, in (0, 1).
    gain_bound : float or None
        Relative bound of the gain (not identifiable with the mass); None: the base configuration's
        ``[stability.uncertainty] gain``, else 0.1.
    max_delay : int or None
        Unmodelled delay of the set, samples; None: the base's ``max_delay``, else 1.
    grid_points : int
        Grid points per uncertain parameter (2: the corners of the box; 3 adds the mid-points).
    friction : str or None
        Friction model identified (``identify_loop``'s ``friction``); None: ``"static"``.
    """

    ci_factor: float = 2.0
    min_bound: float = 0.05
    max_bound: float = 0.5
    gain_bound: float | None = None
    max_delay: int | None = None
    grid_points: int = 3
    friction: str | None = None

    def __post_init__(self):
        real("ci_factor", self.ci_factor, lo=0.0, lo_open=True)
        real("min_bound", self.min_bound, lo=0.0, hi=1.0, lo_open=True, hi_open=True)
        real("max_bound", self.max_bound, lo=self.min_bound, hi=1.0, hi_open=True)
        if self.gain_bound is not None:
            real("gain_bound", self.gain_bound, lo=0.0, hi=1.0, hi_open=True)
        if self.max_delay is not None and (isinstance(self.max_delay, bool) or not isinstance(self.max_delay, int)
                                           or not 0 <= self.max_delay <= 100):
            raise ConfigError(f"max_delay: expected an integer in [0, 100], got {self.max_delay!r}")
        if isinstance(self.grid_points, bool) or not isinstance(self.grid_points, int) or not 2 <= self.grid_points <= 11:
            raise ConfigError(f"grid_points: expected an integer in [2, 11], got {self.grid_points!r}")


@dataclass(frozen=True)
class Candidate:
    """One law setting the search checked: its law table, whether it is GO, and the check's reasons."""

    law: dict
    go: bool
    reasons: tuple
    summary: str


@dataclass(frozen=True, eq=False)
class CommissionResult:
    """What :func:`commission` found and wrote (``files``: name -> path)."""

    go: bool
    law: dict | None
    uncertainty: dict
    identification: Any
    candidates: tuple
    files: dict = field(default_factory=dict)
    first_signal: dict | None = None
    advice: tuple = ()

    def to_json_dict(self) -> dict:
        return {"go": self.go, "law": self.law, "uncertainty": self.uncertainty,
                "identified": dict(self.identification.params), "ci95": {k: list(v) for k, v in
                                                                       self.identification.ci95.items()},
                "candidates": [{"law": c.law, "go": c.go, "reasons": list(c.reasons)} for c in self.candidates],
                "files": {k: str(v) for k, v in self.files.items()}, "first_signal": self.first_signal,
                "advice": list(self.advice)}


# ----------------------------------------------------------------------------------------------
# the uncertainty set
# ----------------------------------------------------------------------------------------------
def uncertainty_from_identification(ident, base_unc: dict | None, settings: CommissionSettings) -> dict:
    """The ``[stability.uncertainty]`` table sized from ``ident``'s 95 % intervals (module docstring, step 3)."""
    base_unc = dict(base_unc or {})
    out: dict[str, Any] = {}
    for k in ("M", "C", "Ks"):
        v = ident.params.get(k)
        ci = ident.ci95.get(k)
        if v is None or ci is None or v == 0.0 or float(ci[0]) <= 0.0 <= float(ci[1]):
            # not identified, or not significant (its interval contains 0: e.g. no spring): a relative bound
            # would mean nothing, and the parameter is not perturbed
            out[k] = 0.0
            continue
        half = 0.5 * (float(ci[1]) - float(ci[0]))
        rel = settings.ci_factor * half / abs(float(v))
        out[k] = float(min(settings.max_bound, max(settings.min_bound, rel)))
    g = settings.gain_bound if settings.gain_bound is not None else float(base_unc.get("gain", 0.1))
    out["gain"] = float(g)
    out["max_delay"] = int(settings.max_delay if settings.max_delay is not None else base_unc.get("max_delay", 1))
    out["delay_location"] = base_unc.get("delay_location", "output")
    out["method"] = "grid"
    out["grid_points"] = int(settings.grid_points)
    return out


# ----------------------------------------------------------------------------------------------
# the law search
# ----------------------------------------------------------------------------------------------
def _check(raw: dict, path: str):
    from .stability.checker import check_config
    from .config import parse_config

    cfg = parse_config(copy.deepcopy(raw), path)
    return check_config(cfg)


def _summary(rep) -> str:
    rb = rep.robust
    s = f"{'GO' if rep.go else 'NO-GO'}: {rep.verdict_scope}: {rep.verdict}"
    if rb is not None:
        s += f"; worst ||T|| = {rb.worst_lifted_norm:.4g}"
    return s


def _try(raw: dict, law: dict, path: str, tried: list) -> Any:
    trial = dict(raw, law=law)
    rep = _check(trial, path)
    tried.append(Candidate(copy.deepcopy(law), bool(rep.go), tuple(rep.go_reasons), _summary(rep)))
    return rep


def _search_plant_inversion(raw, law, path, tried):
    rep = _try(raw, law, path, tried)
    for _ in range(3):
        rb = rep.robust
        bmax = None if rb is None else rb.beta_max
        if bmax is not None and bmax > 0.02:
            beta = float(min(1.0, 0.9 * bmax))
            cand = dict(law, beta=round(beta, 4))
            if cand != law or not rep.go:
                r2 = _try(raw, cand, path, tried)
                if r2.go:
                    return cand
            elif rep.go:
                return law
        # no beta passes with this Q: lower its cut-off to 80 % of the safe one (at the configured beta)
        q = dict(law.get("q") or {"type": "butterworth", "order": 4, "cutoff_hz": 70.0, "zero_phase": True})
        qmax = None if rb is None else rb.q_cutoff_max_hz
        if q.get("type", "butterworth") != "butterworth" or qmax is None:
            break
        cutoff = round(min(float(q.get("cutoff_hz", 70.0)), 0.8 * float(qmax)), 3)
        if cutoff >= float(q.get("cutoff_hz", 70.0)):
            break  # nothing lower to try
        law = dict(law, q=dict(q, cutoff_hz=cutoff))
        rep = _try(raw, law, path, tried)
        if rep.go and (rep.robust is None or rep.robust.beta_max is None):
            return law  # GO with no larger beta to try
    return next((c.law for c in reversed(tried) if c.go), None)


def _search_noilc(raw, law, path, tried):
    wdu0 = float(law.get("wdu", 1e-4))
    ladder = [w for w in WDU_LADDER if w >= wdu0 * (1 - 1e-12)] or [wdu0]
    if ladder[0] != wdu0:
        ladder.insert(0, wdu0)
    for wdu in ladder:
        for wu in ((float(law.get("wu", 0.0)),) if float(law.get("wu", 0.0)) > 0 else (0.0, wdu / 100)):
            cand = dict(law, wdu=wdu, wu=wu)
            if _try(raw, cand, path, tried).go:
                return cand
    return None


def _search_gains(raw, law, path, tried, keys):
    for f in GAIN_FACTORS:
        cand = dict(law, **{k: float(law[k]) * f for k in keys if k in law})
        if _try(raw, cand, path, tried).go:
            return cand
    return None


def search_law(raw: dict, path: str) -> tuple[dict | None, list]:
    """The most aggressive GO setting of the base configuration's law family, and every candidate tried."""
    law = dict(raw["law"])
    kind = law.get("type")
    tried: list[Candidate] = []
    if kind == "plant-inversion":
        best = _search_plant_inversion(raw, law, path, tried)
    elif kind in ("noilc", "constrained-noilc"):
        best = _search_noilc(raw, law, path, tried)
    elif kind == "pd-type":
        best = _search_gains(raw, law, path, tried, ("kp", "kd"))
    elif kind == "gradient":
        best = _search_gains(raw, dict(law, gamma=float(law.get("gamma", 1.0))), path, tried, ("gamma",))
    else:
        raise ConfigError("law.type: commission searches the settings of 'plant-inversion', 'noilc', "
                          f"'constrained-noilc', 'pd-type' or 'gradient', got {kind!r}")
    return best, tried


def _advice(tried: list, unc: dict) -> list[str]:
    """What would make the last candidate GO: the check's own suggestions, and the uncertainty set's size."""
    out = []
    if not tried:
        return out
    last = tried[-1]
    out += [f"the last candidate {last.law} fails: {r}" for r in last.reasons]
    wide = {k: unc[k] for k in ("M", "C", "Ks") if unc.get(k, 0) >= 0.2}
    if wide:
        out.append(f"the uncertainty set is wide ({', '.join(f'{k} ±{v:.0%}' for k, v in wide.items())}): longer or "
                   "better excited logs (a multisine and sines at two amplitudes) narrow the confidence intervals")
    if any("noise" in r for r in last.reasons):
        out.append("the noise analysis fails: a lower Q cut-off or a larger wdu trades speed for noise")
    if any("constrained" in r for r in last.reasons):
        out.append("the feedback loop alone leaves the constrained band: a slower reference or wider limits")
    return out


# ----------------------------------------------------------------------------------------------
# the whole procedure
# ----------------------------------------------------------------------------------------------
def _load_logs(paths, map_path):
    from .io.load import load_log

    return [load_log(p, map_path) for p in paths]


def _rebase_references(raw: dict, base_dir: Path, out_dir: Path) -> dict:
    """``csv:PATH`` references of the base made relative to the output folder (where the config is written)."""
    import os

    from .signals import csv_reference_path

    def fix(ref):
        if isinstance(ref, str) and ref.startswith("csv:"):
            p, col = csv_reference_path(ref, str(base_dir))
            rel = os.path.relpath(p.resolve(), out_dir.resolve())
            return "csv:" + rel + (f":{col}" if col is not None else "")
        return ref

    task = raw.get("task")
    if isinstance(task, dict):
        task = dict(task)
        if "reference" in task:
            task["reference"] = fix(task["reference"])
        if isinstance(task.get("schedule"), list):
            task["schedule"] = [dict(s, reference=fix(s.get("reference"))) for s in task["schedule"]]
        raw = dict(raw, task=task)
    return raw


def commission(log_paths, config_path, out_dir, *, map_path=None, settings: CommissionSettings | None = None,
               force: bool = False) -> CommissionResult:
    """Identify, model, check, choose the law settings, write the GO configuration, the first signal and a report.

    Parameters
    ----------
    log_paths : sequence of path
        Logs of fixed-controller trials (any format ``nnilc_opt.io.load_log`` reads; ``map_path`` for a
        .mat or CSV log), with the base configuration's controller running (``u = 0``).
    config_path : path
        The base configuration: ``[rig]`` (sampling time, controller, series dynamics, sensor, limits, the
        gain, the friction model's kind), ``[task]`` and the ``[law]`` whose family is searched.
    out_dir : path
        Folder written: ``commissioned.toml``, ``identified.toml``, ``session/``, ``next.csv`` (+ sidecar),
        ``trial0.h5``, ``report.md``, ``commission.json`` and figures.

    Returns
    -------
    CommissionResult
    """
    from .config import load_config
    from .config.write import dumps_toml
    from .rig.identify.loop import identify_loop

    settings = settings or CommissionSettings()
    log_paths = [Path(p) for p in log_paths]
    if not log_paths:
        raise ConfigError("LOG: expected at least one log of a fixed-controller trial")
    config_path = Path(config_path)
    out = Path(out_dir)
    base = load_config(config_path)
    if not base.single:
        raise ConfigError(f"{config_path}: commission needs a single [law] table (not [variants])")
    if getattr(base.model, "linear", None) is not None:
        raise ConfigError("rig.plant.type: commission identifies a rigid-body plant (type = \"rigid-body\"); give the "
                          "extra dynamics as [rig.series]")
    if base.schedule is None:
        raise ConfigError(f"{config_path}: missing [task] table (commission checks the law on its reference)")
    _check_outputs(out, config_path, log_paths, map_path, force)
    out.mkdir(parents=True, exist_ok=True)
    logs = _load_logs(log_paths, map_path)
    ident = identify_loop(logs, base.model, friction=settings.friction or "static")
    rig_table = tomllib.loads(ident.rig_toml())["rig"]
    if getattr(ident, "frf", None) is not None:
        try:
            from .rig.identify.frf import plot_frf

            plot_frf(ident.frf, out / "identification.png", title="measured frequency response and the identified model",
                     model=ident.rig.plant())
        except ImportError:
            pass
    raw = copy.deepcopy(base.raw)
    raw = _rebase_references(raw, config_path.parent, out)
    keep = {k: v for k, v in (raw.get("rig") or {}).items()
            if k not in ("actuator", "plant", "friction", "friction_params", "series", "controller", "ts")}
    raw["rig"] = {**keep, **rig_table}  # the base's sensor, name, delay and preset stay; the identified model wins
    raw.pop("plant", None)  # the identified model is the plant the check and the emulated trial use
    base_unc = ((base.raw.get("stability") or {}).get("uncertainty") or {})
    unc = uncertainty_from_identification(ident, base_unc, settings)
    stab = dict(raw.get("stability") or {})
    stab["uncertainty"] = unc
    raw["stability"] = stab
    target = out / "commissioned.toml"
    best, tried = search_law(raw, str(target))
    files: dict[str, Path] = {}
    files["identified"] = _write_text(out / "identified.toml", ident.rig_toml())
    first = None
    advice: tuple = ()
    if best is not None:
        raw["law"] = best
        header = (f"written by nnilc-opt commission from {', '.join(p.name for p in log_paths)} and {config_path.name}\n"
                  f"GO in nnilc-opt check over the uncertainty set below (sized from the identification)")
        files["config"] = _write_text(target, dumps_toml(raw, header))
        rep = _check(tomllib.loads(target.read_text(encoding="utf-8")), str(target))
        if not rep.go:  # the written file must be what was checked
            raise ConfigError(f"{target}: the written configuration is not GO ({list(rep.go_reasons)}); a bug")
        first = _first_signal(target, out, files, force)
    else:
        advice = tuple(_advice(tried, unc))
    result = CommissionResult(go=best is not None, law=best, uncertainty=unc, identification=ident,
                              candidates=tuple(tried), files=files, first_signal=first, advice=advice)
    _report(result, out, log_paths, config_path, files)
    return result


def _write_text(path: Path, text: str) -> Path:
    from .atomic import atomic_write_text

    atomic_write_text(path, text)
    return path


def _check_outputs(out: Path, config_path: Path, log_paths, map_path, force: bool) -> None:
    from .outputs import Output, check_outputs

    outs = [Output(out / "commissioned.toml", "config", "--out"), Output(out / "identified.toml", "config", "--out"),
            Output(out / "next.csv", "next-signal", "--out"), Output(out / "next.csv.json", "next-signal-sidecar", "--out"),
            Output(out / "trial0.h5", "campaign-log", "--out"), Output(out / "commission.json", "json", "--out"), Output(out / "identification.png", "figure", "--out"),
            Output(out / "first_signal.png", "figure", "--out"),
            Output(out / "session" / "rig.state", "state", "--out", force_needed=True)]
    ins = {"--config": config_path, **{f"LOG {i + 1}": p for i, p in enumerate(log_paths)}, "--map": map_path}
    check_outputs(outs, ins, force=force)
    rp = out / "report.md"
    if rp.exists() and not _ours(rp):
        raise ConfigError(f"--out: {rp} exists and was not written by nnilc-opt commission; choose another folder")
    for p in ins.values():
        if p is not None and rp.exists() and Path(p).resolve() == rp.resolve():
            raise ConfigError(f"--out: {rp} is an input of the command")


_REPORT_MARK = "<!-- written by nnilc-opt commission -->"


def _ours(p: Path) -> bool:
    try:
        with open(p, encoding="utf-8", errors="replace") as fh:
            return fh.readline().strip() == _REPORT_MARK
    except OSError:
        return False


def _first_signal(config: Path, out: Path, files: dict, force: bool) -> dict:
    """``session init`` -> ``session emulate-trial`` (trial 0 on the identified model) -> ``session next``."""
    from .rig.session_io import emulate_trial, session_init, session_next

    sess = out / "session" / "rig.state"
    u0 = out / "session" / "u0.csv"
    log = out / "trial0.h5"
    nxt = out / "next.csv"
    for p in (log,):
        if p.exists():
            p.unlink()  # the emulated trial of an earlier commission into this folder (checked: ours)
    session_init(str(config), str(sess), str(u0), force=force)  # an earlier session is replaced with --force only
    t0 = emulate_trial(str(sess), str(u0), str(log), config_path=str(config))
    doc = session_next(str(log), str(sess), str(nxt))
    files.update(session=sess, trial0=log, next_signal=nxt)
    doc = dict(doc, trial0_mse_mm2=t0["mse_mm2"])
    try:
        _plot_first_signal(log, nxt, out / "first_signal.png")
        files["first_signal_figure"] = out / "first_signal.png"
    except ImportError:  # matplotlib is an optional extra
        pass
    return doc


def _plot_first_signal(log: Path, nxt: Path, path: Path) -> None:
    """Trial 0's tracking error and the first learned signal, over time."""
    from matplotlib.figure import Figure

    from .atomic import save_figure
    from .io import read_campaign
    from .rig.session_io import read_next_signal

    import numpy as np

    camp = read_campaign(log)
    tr = camp.trials[-1]
    u, _, doc = read_next_signal(nxt)
    fig = Figure(figsize=(7.0, 4.5))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    e = np.asarray(tr.channels["reference"]) - np.asarray(tr.channels["measured_output"])
    t = np.arange(e.size) * camp.ts
    ax1.plot(t, e, lw=0.8)
    ax1.set_ylabel("trial 0 error r - y [mm]")
    ax1.grid(True, alpha=0.3)
    ax2.plot(t[: u.size], u, lw=0.8, color="C1")
    unit = "mm" if doc.get("architecture", "serial") == "serial" else "V"
    ax2.set_ylabel(f"learned signal u1 [{unit}]")
    ax2.set_xlabel("time [s]")
    ax2.grid(True, alpha=0.3)
    fig.suptitle("trial 0 (identified model, feedback only) and the first learned signal")
    save_figure(fig, path)


def _fmt(x) -> str:
    return "—" if x is None else f"{x:.5g}" if isinstance(x, float) else str(x)


def _report(result: CommissionResult, out: Path, log_paths, config_path: Path, files: dict) -> None:
    from .atomic import atomic_write_text
    from .jsonout import dumps

    ident = result.identification
    lines = [_REPORT_MARK, "# Commissioning report", ""]
    lines.append(f"**Verdict: {'GO' if result.go else 'NO-GO'}.** Base configuration `{config_path.name}`; logs: "
                 + ", ".join(f"`{p.name}`" for p in log_paths) + ".")
    lines += ["", "## 1. Identified model", "", "| parameter | value | 95 % interval | relative std |", "|---|---|---|---|"]
    for k, v in ident.params.items():
        ci = ident.ci95.get(k)
        rs = ident.rel_std.get(k)
        lines.append(f"| {k} | {_fmt(float(v))} | {'—' if ci is None else f'[{ci[0]:.5g}, {ci[1]:.5g}]'} | "
                     f"{'—' if rs is None else f'{100 * rs:.3g} %'} |")
    summ = getattr(ident, "summary", None)
    if callable(summ):
        lines += ["", "```text", summ().rstrip(), "```"]
    lines += ["", "The `[rig]` table (also in `identified.toml`):", "", "```toml", ident.rig_toml().rstrip(), "```"]
    if (out / "identification.png").exists():
        lines += ["", "![frequency response](identification.png)"]
    u = result.uncertainty
    lines += ["", "## 2. Uncertainty set", "",
              f"Sized from the 95 % intervals: M ±{u['M']:.1%}, C ±{u['C']:.1%}, Ks ±{u['Ks']:.1%}, gain ±{u['gain']:.1%} "
              f"(not identifiable with the mass: the base configuration's bound), delay up to {u['max_delay']} "
              f"sample(s) ({u['delay_location']}), grid of {u['grid_points']} points per parameter.", "",
              "## 3. Law settings checked", "", "| # | law | verdict |", "|---|---|---|"]
    for i, c in enumerate(result.candidates):
        law = ", ".join(f"{k} = {v}" for k, v in c.law.items() if k != "q")
        if "q" in c.law:
            law += f", q = {c.law['q']}"
        lines.append(f"| {i + 1} | {law} | {c.summary} |")
    if result.go:
        lines += ["", f"Chosen (the most aggressive GO setting): `{result.law}`; written to `commissioned.toml`."]
        fs = result.first_signal or {}
        lines += ["", "## 4. First learned signal", "",
                  "`session init` on `commissioned.toml`, trial 0 run on the identified model (`session emulate-trial`: "
                  "the model stands in for the rig), `session next` -> `next.csv` (load it into the rig for trial 1)."]
        lines += [f"- trial 0 MSE (identified model, feedback only): {_fmt(fs.get('trial0_mse_mm2'))} mm²",
                  f"- largest predicted command of trial 1: {_fmt(fs.get('max_abs_predicted_command_V'))} V within "
                  f"{fs.get('limits_V')} V; status `{fs.get('status')}`"]
        if (out / "first_signal.png").exists():
            lines += ["", "![first learned signal](first_signal.png)"]
    else:
        lines += ["", "**No setting passes.** What fails and what would fix it:", ""]
        lines += [f"- {a}" for a in result.advice]
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    files["report"] = out / "report.md"
    atomic_write_text(out / "commission.json", dumps(result.to_json_dict(), indent=2) + "\n")
    files["json"] = out / "commission.json"

