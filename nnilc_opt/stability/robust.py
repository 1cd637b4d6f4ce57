r"""Robustness: an uncertainty set of true plants around a rig, its members and the robust verdict.

:class:`UncertaintySet` (relative bounds on the actuator's M, C, Ks, gain -- or a tf/ss plant's gain and
pole/zero frequencies -- and an unmodelled delay)
gives :class:`UncertainMember` plants; :func:`robust_analysis` evaluates the frequency
condition on every member, the lifted conditions on the worst ones, the largest safe learning
gain and Q cut-off, and returns a :class:`RobustResult` with a verdict from certified
quantities only (:func:`~nnilc_opt.stability.report.certified_verdict`).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Callable, Literal, Mapping

import numpy as np
from scipy.sparse.linalg import LinearOperator

from ..errors import StabilityConfigError
from ..filters import QFilter
from ..laws.linear import LinearUpdate
from ..lifted import ToeplitzOperator, markov_parameters, relative_degree
from ..plant import Actuator, DiscreteSS, Rig, closed_loop, freqresp
from ._common import as_float, as_int, jsonify
from .frequency import first_max, frequency_grid, frequency_parts, gain_interval
from .lifted import lifted_analysis
from .operators import head_operator, lanczos_svd, trial_map
from .report import certified_verdict

__all__ = ["UncertaintySet", "UncertainMember", "RobustResult", "robust_analysis", "member_toeplitz",
           "butterworth_family"]


@dataclass(frozen=True)
class UncertaintySet:
    r"""A set of true plants around a rig: relative bounds and an unmodelled delay.

    Rigid-body rig: members ``rig.with_(actuator=Actuator(M (1 + δ_M), C (1 + δ_C), Ks (1 + δ_Ks), gain (1 + δ_g)))``
    with :math:`|δ_x| \le` the bound, plus a delay of ``0..max_delay`` samples. A tf/ss plant
    (``rig.linear``): ``gain`` scales its gain and ``poles`` its pole and zero frequencies (``M``,
    ``C``, ``Ks`` do not apply); ``poles`` also scales a continuous series filter
    (``rig.series_continuous``). Frequency scaling of a continuous model :math:`(A, B, C)`:

    .. math::

        A' = (1 + δ_p) A,\quad B' = (1 + δ_p) B \quad\Rightarrow\quad G'(s) = G\big(s / (1 + δ_p)\big),

    every pole and zero times :math:`1 + δ_p`, the DC gain unchanged (a discrete plant through its
    continuous equivalent, :meth:`nnilc_opt.plant.LinearPlant.scaled`).

    Parameters
    ----------
    M, C, Ks, gain : float
        Relative bounds in [0, 1) (``gain`` is ``Kt*Ka``, or a tf/ss plant's gain).
    max_delay : int
        Largest unmodelled delay, samples (>= 0).
    delay_location : {"output", "input"}
        ``"output"``: the delay acts on the learned-signal-to-output map as the ILC sees
        it (frequency response times :math:`z^{-d}`, lifted G shifted by ``d`` samples);
        ``"input"``: an actuator input delay inside the feedback loop (changes the
        closed loop, may destabilize it).
    method : {"grid", "montecarlo"}
    grid_points : int
        Points per uncertain parameter on the grid (>= 2; 3 gives {-b, 0, +b}).
    n : int
        Number of Monte-Carlo members.
    seed : int
        Seed of the Monte-Carlo draw (``numpy.random.default_rng(seed)``).
    include_nominal : bool
        Always include the unperturbed plant.
    poles : float
        Relative bound in [0, 1) of the pole and zero frequencies of a tf/ss plant and of a
        continuous series filter (refused > 0 on a rig with neither).
    """

    M: float = 0.2
    C: float = 0.2
    Ks: float = 0.2
    gain: float = 0.2
    max_delay: int = 0
    delay_location: Literal["output", "input"] = "output"
    method: Literal["grid", "montecarlo"] = "grid"
    grid_points: int = 3
    n: int = 64
    seed: int = 0
    include_nominal: bool = True
    poles: float = 0.0

    def __post_init__(self):
        for f in ("M", "C", "Ks", "gain", "poles"):
            as_float(f"uncertainty.{f}", getattr(self, f), lo=0.0, hi=1.0, hi_open=True)
        as_int("uncertainty.max_delay", self.max_delay, 0)
        if self.delay_location not in ("output", "input"):
            raise StabilityConfigError(f"uncertainty.delay_location: expected 'output' or 'input', got {self.delay_location!r}")
        if self.method not in ("grid", "montecarlo"):
            raise StabilityConfigError(f"uncertainty.method: expected 'grid' or 'montecarlo', got {self.method!r}")
        as_int("uncertainty.grid_points", self.grid_points, 2)
        as_int("uncertainty.n", self.n, 1)
        as_int("uncertainty.seed", self.seed, 0)
        if not isinstance(self.include_nominal, (bool, np.bool_)):
            raise StabilityConfigError(f"uncertainty.include_nominal: expected a bool, got {self.include_nominal!r}")

    @classmethod
    def from_mapping(cls, d: Mapping | None, where: str = "stability.uncertainty") -> "UncertaintySet | None":
        """Build from a config table (keys = the field names); ``None`` gives ``None``."""
        if d is None:
            return None
        if not isinstance(d, Mapping):
            raise StabilityConfigError(f"{where}: expected a table, got {type(d).__name__}")
        allowed = set(cls.__dataclass_fields__)
        unknown = set(d) - allowed
        if unknown:
            raise StabilityConfigError(f"{where}: unknown key(s) {sorted(unknown)}; expected some of {sorted(allowed)}")
        return cls(**dict(d))

    def axes(self, rig: Rig) -> tuple[str, ...]:
        """The uncertain parameters of ``rig``: ``M, C, Ks, gain`` (rigid body) or ``gain`` (tf/ss plant),
        then ``poles`` where the rig has frequencies to scale and the bound is > 0."""
        scalable = rig.linear is not None or rig.series_continuous is not None
        if self.poles > 0 and not scalable:
            raise StabilityConfigError("uncertainty.poles: the rig has no tf/ss [rig.plant] and no continuous "
                                       "(domain = \"s\") [rig.series] whose pole and zero frequencies it could scale; "
                                       f"expected poles = 0, got {self.poles:g}")
        names = ("M", "C", "Ks", "gain") if rig.linear is None else ("gain",)
        return names + (("poles",) if self.poles > 0 else ())

    def members(self, rig: Rig) -> list["UncertainMember"]:
        """The members around ``rig`` (deterministic: the grid in product order, or the seeded draw)."""
        a = rig.actuator
        names = self.axes(rig)
        na = len(names)
        bounds = [getattr(self, k) for k in names]
        delays = list(range(self.max_delay + 1))
        rels: list[tuple] = []
        if self.method == "grid":
            axes = [np.linspace(-b, b, self.grid_points) if b > 0 else np.array([0.0]) for b in bounds]
            for combo in itertools.product(*axes, delays):
                rels.append(tuple(float(x) for x in combo[:na]) + (int(combo[na]),))
        else:
            rng = np.random.default_rng(self.seed)
            for _ in range(self.n):
                dlt = tuple(float(rng.uniform(-b, b)) if b > 0 else 0.0 for b in bounds)
                rels.append(dlt + (int(rng.integers(0, self.max_delay + 1)),))
        nominal = (0.0,) * na + (0,)
        if self.include_nominal and nominal not in rels:
            rels.insert(0, nominal)
        out = []
        for r in rels:
            d = dict(zip(names, r[:na]))
            kw: dict = {}
            if rig.linear is None:
                act = Actuator(M=a.M * (1 + d["M"]), C=a.C * (1 + d["C"]), Ks=a.Ks * (1 + d["Ks"]),
                               gain=a.gain * (1 + d["gain"]))
                kw["actuator"] = act
                params = {"M": act.M, "C": act.C, "Ks": act.Ks, "gain": act.gain}
            else:
                kw["linear"] = rig.linear.scaled(1 + d["gain"], 1 + d.get("poles", 0.0))
                params = {"gain": 1 + d["gain"]}
            if "poles" in d:
                params["poles"] = 1 + d["poles"]
                if rig.series_continuous is not None and d["poles"] != 0.0:
                    kw["series_continuous"] = _scaled_tf(rig.series_continuous, 1 + d["poles"])
            params["delay"] = r[na]
            params.update({f"d{k}": d[k] for k in names})
            out.append(UncertainMember(rig.with_(**kw), r[na], self.delay_location, params))
        return out


def _scaled_tf(tf: tuple, f: float) -> tuple:
    r""":math:`H(s / f)` of a continuous ``(num, den)`` (descending powers): the coefficient of :math:`s^k`
    divided by :math:`f^k`, every pole and zero times ``f``, the DC gain unchanged."""
    num, den = (np.asarray(x, float) for x in tf)
    sc = lambda c: tuple(float(x) for x in c / f ** np.arange(c.size - 1, -1, -1))  # noqa: E731
    return sc(num), sc(den)


@dataclass(frozen=True, eq=False)
class UncertainMember:
    """One true plant of an :class:`UncertaintySet`."""

    rig: Rig
    delay: int
    delay_location: str
    params: dict

    def system(self) -> DiscreteSS:
        """Learned-signal -> output map of the member (with an input delay folded in if asked)."""
        return _member_system(self.rig, self.delay if self.delay_location == "input" else 0)

    def output_delay(self) -> int:
        return self.delay if self.delay_location == "output" else 0


def _member_system(rig: Rig, input_delay: int) -> DiscreteSS:
    p = rig.plant()
    if input_delay:
        n, dly = p.nx, int(input_delay)
        A = np.zeros((n + dly, n + dly))
        A[:n, :n] = p.A
        A[:n, n + dly - 1] = p.B[:, 0]
        for i in range(1, dly):
            A[n + i, n + i - 1] = 1.0
        B = np.zeros((n + dly, 1))
        B[n, 0] = 1.0
        C = np.hstack([p.C, np.zeros((1, dly))])
        p = DiscreteSS(A, B, C, np.zeros((1, 1)), p.dt)
    return closed_loop(p, rig.controller, rig.architecture).siso(0, 1)


@dataclass(frozen=True, eq=False)
class RobustResult:
    r"""The conditions over an :class:`UncertaintySet`.

    Attributes
    ----------
    n_members : int
    robust_frequency : bool
        The pointwise frequency condition holds for every member.
    worst_frequency_sup, worst_frequency_hz : float
    worst_frequency_parameters : dict
    worst_lifted_norm : float
        Largest :math:`\|\bar T\|` among the members evaluated in the lifted domain (the
        ``lifted_top_k`` worst by frequency sup, plus the nominal one).
    worst_parameters : dict
        Parameters of that member.
    worst_spectral_radius : float
    robust_monotonic, robust_asymptotic : bool
        Over the members evaluated in the lifted domain.
    margin : float
        ``1 - worst_lifted_norm``.
    beta_name : str
    beta_max : float or None
        Largest learning gain for which the frequency condition holds for every member
        (closed form, :func:`gain_interval`); ``beta_range`` the whole interval.
    beta_max_lifted_norm : float or None
        :math:`\|\bar T\|` at ``0.999 * beta_max`` of the member that binds there (largest
        frequency sup at that gain): the lifted verification of ``beta_max``.
    beta_max_lifted : float or None
        Largest gain with :math:`\|\bar T\| < 1` for the lifted-evaluated members
        (bisection; only with ``beta_search="lifted"``).
    verdict, verdict_reason : str
        The robust verdict from certified quantities (see :func:`certified_verdict`):
        ``"monotonic"`` needs the frequency condition on every member and
        :math:`\|\bar T\| + r < 1` on every lifted-evaluated member; ``"divergent"`` an
        unstable feedback loop or a certified ρ > 1 of the worst member; otherwise the
        worst member's certified verdict, or ``"undetermined"``.
    q_cutoff_max_hz : float or None
        Largest cut-off of the law's Q family (the same Butterworth order and phase, or
        the 4th-order zero-phase Butterworth when the law has no Q) for which the
        frequency condition holds over every member at the configured gain (every
        cut-off below it down to 1 Hz too); ``None`` if there is none or the Q is not a
        Butterworth. ``q_cutoff_hz`` is the configured one.
    unstable_members : int
        Members whose feedback loop itself is unstable (they fail every condition).
    members : tuple of dict
        Per-member parameters and frequency sup (and lifted values where computed).
    freqs_hz, T_worst, T_envelope : ndarray
        Worst-case curves for plotting.
    """

    n_members: int
    robust_frequency: bool
    worst_frequency_sup: float
    worst_frequency_hz: float
    worst_frequency_parameters: dict
    worst_lifted_norm: float
    worst_parameters: dict
    worst_spectral_radius: float
    robust_monotonic: bool
    robust_asymptotic: bool
    margin: float
    beta_name: str
    beta: float | None
    beta_max: float | None
    beta_range: tuple | None
    beta_max_lifted_norm: float | None
    beta_max_lifted: float | None
    unstable_members: int
    method: str
    seed: int
    members: tuple
    freqs_hz: np.ndarray
    T_nominal: np.ndarray
    T_worst: np.ndarray
    T_envelope: np.ndarray
    timings: dict = field(default_factory=dict)
    verdict: str = ""
    verdict_reason: str = ""
    q_cutoff_max_hz: float | None = None
    q_cutoff_family: str = ""
    q_cutoff_hz: float | None = None

    def to_json_dict(self, include_members: bool = True) -> dict:
        keys = ["verdict", "verdict_reason", "n_members", "robust_frequency", "worst_frequency_sup", "worst_frequency_hz",
                "worst_frequency_parameters", "worst_lifted_norm", "worst_parameters", "worst_spectral_radius",
                "robust_monotonic", "robust_asymptotic", "margin", "beta_name", "beta", "beta_max", "beta_range",
                "beta_max_lifted_norm", "beta_max_lifted", "q_cutoff_hz", "q_cutoff_max_hz", "q_cutoff_family",
                "unstable_members", "method", "seed", "timings"]
        d = {k: getattr(self, k) for k in keys}
        if include_members:
            d["members"] = list(self.members)
        return jsonify(d)


def member_toeplitz(sys: DiscreteSS, N: int, out_delay: int) -> ToeplitzOperator:
    r"""Lifted learned-signal-to-output map of a member: the Markov parameters of ``sys`` delayed by
    ``out_delay`` samples, :math:`h^{(d)}_k = h_{k-d}` (zero for :math:`k < d`), as a Toeplitz operator."""
    h = markov_parameters(sys, N)
    if out_delay:
        h = np.r_[np.zeros(out_delay), h[: N - out_delay]]
    return ToeplitzOperator(h, sys.dt)


def butterworth_family(q: QFilter | None, ts: float) -> tuple[int, bool, float | None] | None:
    """``(order, zero_phase, cutoff_hz)`` of a Butterworth Q (verified against its coefficients), ``(4, True, None)``
    for no Q, ``None`` for another filter."""
    import re

    if q is None:
        return 4, True, None
    m = re.fullmatch(r"Butterworth order (\d+), ([0-9.eE+-]+) Hz", q.name or "")
    if not m:
        return None
    order, fc = int(m.group(1)), float(m.group(2))
    try:
        ref = QFilter.butterworth(order, fc, ts, zero_phase=q.zero_phase)
    except Exception:  # noqa: BLE001 - a name that does not rebuild is simply not this family
        return None
    if len(ref.b) != len(q.b) or not (np.allclose(ref.b, q.b, rtol=1e-9, atol=0) and np.allclose(ref.a, q.a, rtol=1e-9)):
        return None
    return order, bool(q.zero_phase), fc


def _q_cutoff_max(order: int, zero_phase: bool, ts: float, f: np.ndarray, omlg: np.ndarray) -> float | None:
    r"""Largest cut-off with :math:`\max_{m,\omega} |Q_{f_c}(1 - LG_m)| < 1`, every cut-off from 1 Hz up to it
    passing too (a log grid of 60 points, then bisection)."""
    def ok(fc):
        a = QFilter.butterworth(order, fc, ts, zero_phase=zero_phase).effective_frequency_response(f)
        return bool(np.max(np.abs(a[None, :] * omlg)) < 1.0)

    grid = np.geomspace(1.0, 0.45 / ts, 60)
    last = None
    for i, fc in enumerate(grid):
        if not ok(fc):
            break
        last = i
    if last is None:
        return None
    if last == grid.size - 1:
        return float(grid[-1])
    lo, hi = float(grid[last]), float(grid[last + 1])
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        if hi - lo < 1e-3 * lo:
            break
    return lo


def robust_analysis(model_sys: DiscreteSS, base_rig: Rig, upd: LinearUpdate, N: int, unc: UncertaintySet, *,
                    n_freq: int, lifted_top_k: int, beta_search: str, spectrum_k: int, seed: int, lanczos_m: int,
                    make_update: Callable[[float], LinearUpdate] | None, q_family: tuple | None = None) -> RobustResult:
    r"""The conditions of the law's update ``upd`` (prepared on the model) over the members of ``unc``
    around ``base_rig``.

    Every member: the pointwise condition :math:`\sup_\omega |Q(1 - L G_m)| < 1` on
    :func:`~nnilc_opt.stability.frequency.frequency_grid` and the gain interval
    (:func:`~nnilc_opt.stability.frequency.gain_interval`) intersected over the set; the
    ``lifted_top_k`` worst by frequency sup and the nominal one: :func:`lifted_analysis` of
    :math:`T_m = A - B G_m`; the gain ``0.999 beta_max`` verified in the lifted domain on the member
    that binds there (with ``make_update``, the update at another gain), optionally a bisection of
    the largest gain with :math:`\|\bar T\| < 1` (``beta_search="lifted"``); the largest safe Q
    cut-off of the law's Butterworth family ``q_family`` (``(order, zero_phase, cutoff_hz)``,
    :func:`butterworth_family`). ``model_sys`` gives the sampling time. The verdict comes from
    certified quantities only (see :class:`RobustResult`).
    """
    t0 = time.perf_counter()
    ts = model_sys.dt
    members = unc.members(base_rig)
    f = frequency_grid(ts, n_freq)
    a = None
    qabs = None
    gain0 = upd.gain
    table = []
    curves = []
    sups = []
    deltas = []
    omlgs = []
    unstable = 0
    for mem in members:
        sysm = mem.system()
        stable = bool(np.max(np.abs(sysm.poles())) < 1.0)
        row = dict(mem.params)
        row["feedback_stable"] = stable
        if not stable:
            unstable += 1
            row.update(frequency_sup=math.inf, worst_frequency_hz=0.0)
            table.append(row)
            curves.append(np.full(f.size, np.inf, dtype=complex))
            sups.append(math.inf)
            deltas.append(None)
            continue
        od = mem.output_delay()
        g, lf, a, tf = frequency_parts(lambda ff, sysm=sysm, od=od: freqresp(sysm, ff) * np.exp(-2j * np.pi * ff * ts * od),
                                   upd, f, ts)
        qabs = np.abs(a)
        i = first_max(np.abs(tf))
        row.update(frequency_sup=float(np.max(np.abs(tf))), worst_frequency_hz=float(f[i]))
        table.append(row)
        curves.append(tf)
        sups.append(float(np.max(np.abs(tf))))
        deltas.append(lf * g / gain0 if gain0 else None)
        omlgs.append(1.0 - lf * g)
    sups_a = np.asarray(sups)
    iw = first_max(sups_a)
    t_freq = time.perf_counter() - t0
    # beta range over the set (closed form, frequency condition)
    beta_rng = None
    if gain0 and unstable == 0:
        lo, hi = 0.0, math.inf
        empty = False
        for dl in deltas:
            r = gain_interval(dl, qabs)
            if r is None:
                empty = True
                break
            lo, hi = max(lo, r[0]), min(hi, r[1])
        beta_rng = None if empty or hi <= lo else (lo, hi)
    # lifted for the worst members by frequency (and the nominal one)
    order = [i for i in np.argsort(-sups_a, kind="stable") if np.isfinite(sups_a[i])][: max(0, lifted_top_k)]
    if 0 not in order and np.isfinite(sups_a[0]):
        order.append(0)
    worst_norm, worst_rho, worst_i = -1.0, 0.0, None
    all_asym = True
    worst_ub = -1.0
    member_G = {}
    for i in order:
        mem = members[i]
        Gm = member_toeplitz(mem.system(), N, mem.output_delay())
        member_G[i] = Gm
        lr = lifted_analysis(Gm, upd, spectrum_k=1, dense_max_n=0, seed=seed, lanczos_m=min(lanczos_m, 80),
                             compute_error_map=False, rho_effort="cheap")
        table[i].update(lifted_norm=lr.lifted_norm, lifted_norm_residual=lr.lifted_norm_residual,
                        spectral_radius=lr.spectral_radius, spectral_radius_method=lr.spectral_radius_method,
                        spectral_radius_exact=lr.spectral_radius_exact)
        worst_ub = max(worst_ub, lr.lifted_norm + lr.lifted_norm_residual)
        all_asym &= lr.asymptotic
        if lr.lifted_norm > worst_norm:
            worst_norm, worst_i = lr.lifted_norm, i
        worst_rho = max(worst_rho, lr.spectral_radius)
    if unstable:
        worst_norm, all_asym = math.inf, False
        worst_i = next(i for i, r in enumerate(table) if not r["feedback_stable"])
        worst_rho = math.inf
    t_lift = time.perf_counter() - t0 - t_freq
    # verification of beta_max in the lifted domain, optional bisection
    bmax_norm, bmax_lifted = None, None
    if beta_rng is not None and make_update is not None and math.isfinite(beta_rng[1]):
        # the member that binds at beta_max (largest |Q(1 - beta_max Delta)|), verified in the lifted domain
        bb = 0.999 * beta_rng[1]
        ib = int(np.argmax([np.max(np.abs(a * (1 - bb * dl))) for dl in deltas]))
        wm = members[ib]
        Gw = member_toeplitz(wm.system(), N, wm.output_delay())
        ub = make_update(0.999 * beta_rng[1])
        bmax_norm = float(lanczos_svd(_maybe_head(trial_map(Gw, ub), Gw, ub), k=1, seed=seed, m_max=lanczos_m)[0][0])
        if beta_search == "lifted":
            Gs = [(member_toeplitz(members[i].system(), N, members[i].output_delay())) for i in order]

            def worst_at(b):
                u_b = make_update(b)
                return max(float(lanczos_svd(_maybe_head(trial_map(Gi, u_b), Gi, u_b), k=1, seed=seed,
                                             m_max=lanczos_m)[0][0]) for Gi in Gs)

            lo_b, hi_b = 1e-6, 2.0 * beta_rng[1]
            if worst_at(lo_b) < 1.0:
                if worst_at(hi_b) < 1.0:
                    bmax_lifted = hi_b
                else:
                    # ||T(beta)|| is convex in beta (norm of an affine map): bisection on the upper crossing
                    for _ in range(30):
                        mid = 0.5 * (lo_b + hi_b)
                        if worst_at(mid) < 1.0:
                            lo_b = mid
                        else:
                            hi_b = mid
                        if hi_b - lo_b < 1e-4 * hi_b:
                            break
                    bmax_lifted = lo_b
    # ---- the robust verdict, from certified quantities only
    robust_freq = bool(np.all(sups_a < 1.0))
    n_fail = int(np.sum(~(sups_a < 1.0)))

    pkeys = tuple(members[0].params) if members else ()

    def _desc(row):
        rel = [f"{k} {row[k]:+.0%}" for k in pkeys if k.startswith("d") and k != "delay"]
        return ", ".join(rel + [f"delay {row['delay']}"])

    if unstable:
        verdict, why = "divergent", f"{unstable} of {len(members)} members have an unstable feedback loop (pole modulus >= 1)"
    elif worst_ub < 1.0 and robust_freq:
        verdict, why = "monotonic", (f"sup|Q(1 - LG)| < 1 on all {len(members)} members (worst {sups_a[iw]:.4g}) and "
                                     f"||T|| + residual <= {worst_ub:.4g} < 1 on the {len(order)} evaluated in the lifted "
                                     "domain")
    elif worst_i is not None and worst_norm >= 1.0:
        lr_w = lifted_analysis(member_G[worst_i], upd, spectrum_k=1, dense_max_n=0, seed=seed,
                               lanczos_m=min(lanczos_m, 80), compute_error_map=False, rho_effort="full")
        v_w, why_w = certified_verdict(lr_w)
        table[worst_i].update(certified_verdict=v_w, certified_reason=why_w)
        verdict = v_w if v_w != "monotonic" else "undetermined"
        why = f"worst member ({_desc(table[worst_i])}): {why_w}"
    elif not robust_freq:
        verdict, why = "undetermined", (f"the frequency condition fails on {n_fail} of {len(members)} members (worst "
                                        f"sup|Q(1 - LG)| = {sups_a[iw]:.4g} at {table[iw]['worst_frequency_hz']:.4g} Hz, "
                                        f"{_desc(table[iw])}) while ||T|| < 1 on the {len(order)} evaluated at N = {N}")
    else:
        verdict, why = "undetermined", f"worst ||T|| = {worst_norm:.6g} < 1 but its Lanczos residual reaches 1"
    # ---- largest safe Q cut-off of the law's Q family at the configured gain
    qmax, qfam, qcfg = None, "", None
    if q_family is not None and unstable == 0 and omlgs:
        order_q, zp_q, qcfg = q_family
        qfam = f"Butterworth order {order_q}, {'zero-phase' if zp_q else 'causal'}"
        qmax = _q_cutoff_max(order_q, zp_q, ts, f, np.asarray(omlgs))
    timings_rob = time.perf_counter() - t0
    freq_worst = table[iw]
    return RobustResult(
        verdict=verdict, verdict_reason=why, q_cutoff_max_hz=qmax, q_cutoff_family=qfam, q_cutoff_hz=qcfg,
        n_members=len(members), robust_frequency=robust_freq, worst_frequency_sup=float(sups_a[iw]),
        worst_frequency_hz=float(freq_worst.get("worst_frequency_hz", 0.0)),
        worst_frequency_parameters={k: freq_worst[k] for k in pkeys},
        worst_lifted_norm=float(worst_norm),
        worst_parameters={k: table[worst_i][k] for k in pkeys}
        if worst_i is not None else {},
        worst_spectral_radius=float(worst_rho), robust_monotonic=bool(worst_norm < 1.0), robust_asymptotic=bool(all_asym),
        margin=float(1.0 - worst_norm), beta_name=upd.gain_name, beta=gain0,
        beta_max=None if beta_rng is None else float(beta_rng[1]), beta_range=beta_rng,
        beta_max_lifted_norm=bmax_norm, beta_max_lifted=bmax_lifted, unstable_members=unstable, method=unc.method,
        seed=unc.seed, members=tuple(table), freqs_hz=f, T_nominal=curves[0],
        T_worst=curves[iw], T_envelope=np.max(np.abs(np.asarray(curves)), axis=0),
        timings={"frequency_s": t_freq, "lifted_s": t_lift, "total_s": timings_rob})


def _maybe_head(T: LinearOperator, G: ToeplitzOperator, upd: LinearUpdate) -> LinearOperator:
    d = relative_degree(G.h)
    if d and upd.causal_A:
        return head_operator(T, G.N - d)
    return T
