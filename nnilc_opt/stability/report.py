r"""The report of a check: :class:`StabilityReport`, the certified verdicts and the go / no-go.

:func:`certified_verdict` turns a :class:`~nnilc_opt.stability.lifted.LiftedResult` into
``"monotonic"``, ``"asymptotic (transient growth possible)"``, ``"divergent"`` or
``"undetermined"`` from certified quantities only; :class:`StabilityReport` collects every
result of :func:`~nnilc_opt.stability.check` and decides ``go``; ``to_json_dict`` is what
``nnilc-opt check --json`` prints.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from ._common import jsonify

if TYPE_CHECKING:  # annotations only: the result types live with their analyses
    from .frequency import FrequencyResult, HarteResult, QSanity
    from .lifted import LiftedResult
    from .noise import NoiseResult
    from .norm_optimal import NormOptimalResult
    from .robust import RobustResult

__all__ = ["certified_verdict", "ConstrainedGuarantee", "StabilityReport"]


def certified_verdict(lr: LiftedResult) -> tuple[str, str]:
    r"""The convergence verdict of a :class:`LiftedResult` from certified quantities only, and why.

    * ``"monotonic"``: :math:`\|\bar T\| + r_1 < 1` (Lanczos Ritz value plus its residual:
      the value has converged to below 1) and the tail bounded;
    * not monotonic: the Ritz value itself is :math:`\ge 1` (a Ritz value is a lower
      bound of :math:`\|\bar T\|`); then

      - ``"asymptotic (transient growth possible)"`` if ρ is exact (``diagonal``,
        ``symmetric``, ``closed-form``, a well-conditioned ``dense`` eigenvalue) and < 1,
        or a power bound :math:`(\|\bar T^k\| + r_k)^{1/k} < 1` (Gelfand: :math:`\rho \le
        \|T^k\|^{1/k}` for every k);
      - ``"divergent"`` if ρ is exact and > 1 (or the tail grows);
      - ``"undetermined"`` otherwise: ρ of a non-normal, non-triangular operator is only
        estimated (ARPACK / Arnoldi Ritz values of such operators sit anywhere in the
        pseudospectrum, Trefethen and Embree, *Spectra and Pseudospectra*, 2005), and no
        power bound computed is below 1;
    * ``"undetermined"`` when :math:`\|\bar T\| < 1 \le \|\bar T\| + r_1` (not converged
      to a side of 1).
    """
    norm, res = float(lr.lifted_norm), float(lr.lifted_norm_residual)
    tail_ok = lr.tail_spectral_radius is None or lr.tail_spectral_radius <= 1.0 + 1e-12
    exact = lr.spectral_radius_exact and lr.spectral_radius_method in ("diagonal", "symmetric", "closed-form", "dense")
    if norm + res < 1.0 and tail_ok:
        return "monotonic", f"||T|| = {norm:.6g} (Lanczos residual {res:.2g}) < 1"
    if not tail_ok:
        return "divergent", f"the last {lr.relative_degree} samples of the learned signal grow with rate " \
                            f"{lr.tail_spectral_radius:.4g}"
    if norm < 1.0:
        return "undetermined", (f"||T|| = {norm:.6g} < 1 but its Lanczos residual {res:.2g} reaches 1: "
                                "not converged to one side of 1")
    head = f"not monotonic: ||T|| >= {norm:.6g} (Ritz lower bound)"
    if exact:
        rho = float(lr.spectral_radius)
        if rho < 1.0:
            return "asymptotic (transient growth possible)", f"{head}; rho = {rho:.6g} < 1 ({lr.spectral_radius_method}, exact)"
        return "divergent", f"{head}; rho = {rho:.6g} >= 1 ({lr.spectral_radius_method}, exact)"
    best = None
    for key, val in lr.crosscheck.items():
        if key.startswith("norm_T^") and not key.endswith("_residual"):
            k = int(key[len("norm_T^"):])
            b = (float(val) + float(lr.crosscheck.get(f"{key}_residual", 0.0))) ** (1.0 / k)
            if best is None or b < best[1]:
                best = (k, b)
    if best is not None and best[1] < 1.0:
        return "asymptotic (transient growth possible)", (f"{head}; rho <= ||T^{best[0]}||^(1/{best[0]}) = {best[1]:.6g} "
                                                          "< 1 (certified bound)")
    bound = f"; the best power bound min_k ||T^k||^(1/k) = {best[1]:.6g} (k = {best[0]}) is >= 1" if best else ""
    return "undetermined", (f"{head}; rho estimated {lr.spectral_radius:.6g} by {lr.spectral_radius_method} on a "
                            f"non-normal operator is not certified{bound}")


@dataclass(frozen=True)
class ConstrainedGuarantee:
    r"""The guarantee of constrained norm-optimal ILC, checked on the configured task.

    The law plans every trial's total command inside the band
    :math:`[v_{min} + m, v_{max} - m]` (``docs/theory.md``, constrained NOILC): its QP
    keeps :math:`\hat v_{j+1} = v_j + \Delta v` in the band, and an answer outside it is
    refused before it reaches the rig. The plan exists on every trial when the
    feedback loop alone (``u = 0``) keeps the command inside the band: ``u = 0`` is then
    a feasible point of every QP. ``v0_peak_V`` is the largest :math:`|v|` the linear
    loop requests on the task's reference with ``u = 0`` (friction-free: the friction
    margin :math:`m` covers the friction the model knows of).

    Attributes
    ----------
    band : (float, float)
        The band the plan keeps to, V.
    limits : (float, float)
        The law's limits, V.
    margin_V : float
        The prior margin :math:`m` (``margin_V``, or :math:`\kappa F_s / K`).
    v0_range_V : (float, float) or None
        Smallest and largest feedback-alone command on the reference, V; None without a reference.
    unconstrained_peak_V : float or None
        Peak of the unconstrained counterpart's converged command (the noise analysis), V.
    """

    band: tuple
    limits: tuple
    margin_V: float
    v0_range_V: tuple | None
    unconstrained_peak_V: float | None = None

    @property
    def ok(self) -> bool:
        """False only when the feedback loop alone already leaves the band (no plan can keep to it)."""
        if self.v0_range_V is None:
            return True
        lo, hi = self.band
        return lo <= self.v0_range_V[0] and self.v0_range_V[1] <= hi

    @property
    def binding(self) -> bool:
        """The unconstrained counterpart's converged command leaves the band: the limits will bind."""
        lo, hi = self.band
        return self.unconstrained_peak_V is not None and self.unconstrained_peak_V > min(-lo, hi)

    @property
    def verdict(self) -> str:
        lo, hi = self.band
        if self.v0_range_V is None:
            return (f"planned command within [{lo:.4g}, {hi:.4g}] V by construction (no reference given: the "
                    "feedback command is not checked against the band)")
        if not self.ok:
            return (f"not guaranteed: the feedback loop alone requests v in [{self.v0_range_V[0]:.4g}, "
                    f"{self.v0_range_V[1]:.4g}] V on the reference, outside the band [{lo:.4g}, {hi:.4g}] V (limits minus the margin "
                    f"{self.margin_V:.3g} V): no learned signal is needed to leave it; lower the reference's speed or "
                    "amplitude, or widen the limits")
        bind = (f"; the limits bind: the unconstrained law would need up to {self.unconstrained_peak_V:.4g} V, so the "
                "converged error stays above the linear prediction") if self.binding else ""
        return (f"planned command within [{lo:.4g}, {hi:.4g}] V on every trial (u = 0 is feasible: feedback alone "
                f"needs v in [{self.v0_range_V[0]:.4g}, {self.v0_range_V[1]:.4g}] V){bind}")

    def to_json_dict(self) -> dict:
        return jsonify({"ok": self.ok, "verdict": self.verdict, "band_V": list(self.band),
                        "limits_V": list(self.limits), "margin_V": self.margin_V,
                        "v0_range_V": None if self.v0_range_V is None else list(self.v0_range_V),
                        "unconstrained_peak_V": self.unconstrained_peak_V, "binding": self.binding})


@dataclass(frozen=True, eq=False)
class StabilityReport:
    r"""Everything :func:`check` found about one configured loop.

    The verdicts: ``asymptotic`` (:math:`\rho(\bar T) < 1`), ``monotonic``
    (:math:`\|\bar T\|_2 < 1`), ``frequency_condition``
    (:math:`\sup_\omega|Q(1 - LG)| < 1`), ``paper_eq14`` (Eq. 14 as printed, weaker),
    ``harte`` (Eq. 6, plant inversion only), ``robust`` (over an uncertainty set).
    """

    law: str
    N: int
    ts: float
    architecture: str
    lifted: LiftedResult
    frequency: FrequencyResult
    q: QSanity
    beta_name: str
    beta: float | None
    beta_range: tuple | None
    harte: HarteResult | None
    norm_optimal: NormOptimalResult | None
    robust: RobustResult | None
    timings: dict
    notes: tuple
    noise: "NoiseResult | None" = None
    constrained: "ConstrainedGuarantee | None" = None
    hints: tuple = ()

    # --- the headline numbers -------------------------------------------------
    @property
    def asymptotic(self) -> bool:
        return self.lifted.asymptotic

    @property
    def spectral_radius(self) -> float:
        return self.lifted.spectral_radius

    @property
    def monotonic(self) -> bool:
        return self.lifted.monotonic

    @property
    def lifted_norm(self) -> float:
        return self.lifted.lifted_norm

    @property
    def frequency_condition(self) -> bool:
        return self.frequency.frequency_condition

    @property
    def frequency_sup(self) -> float:
        return self.frequency.frequency_sup

    @property
    def worst_frequency_hz(self) -> float:
        return self.frequency.worst_frequency_hz

    @property
    def paper_eq14(self) -> bool:
        return self.frequency.paper_eq14

    @property
    def q_dc_gain(self) -> float:
        return self.q.dc_gain

    @property
    def nominal_verdict(self) -> str:
        """The verdict on the plant analysed (``plant=`` or the model), from certified quantities only.

        ``"monotonic"``, ``"asymptotic (transient growth possible)"``, ``"divergent"`` or
        ``"undetermined"`` (see :func:`certified_verdict`; the reason is ``nominal_reason``).
        """
        return certified_verdict(self.lifted)[0]

    @property
    def nominal_reason(self) -> str:
        return certified_verdict(self.lifted)[1]

    @property
    def verdict(self) -> str:
        """The top-level convergence verdict: the robust one when an uncertainty set was given, else the nominal one."""
        if self.robust is not None:
            return self.robust.verdict
        return self.nominal_verdict

    @property
    def verdict_scope(self) -> str:
        return f"robust over {self.robust.n_members} members" if self.robust is not None else "nominal"

    @property
    def go_reasons(self) -> tuple:
        """Why the loop is not safe to run (empty: go)."""
        out = []
        if self.verdict != "monotonic":
            why = self.robust.verdict_reason if self.robust is not None else self.nominal_reason
            out.append(f"{self.verdict_scope}: {self.verdict}: {why}")
        if self.robust is not None and self.nominal_verdict != "monotonic":
            out.append(f"nominal: {self.nominal_verdict}: {self.nominal_reason}")
        if self.noise is not None and not self.noise.ok:
            flags = self.noise.verdict.split("; ")
            if self.constrained is not None:  # the constrained law stops at its band: judged by its own guarantee
                flags = [f for f in flags if f != "command leaves the limits"]
            if flags:
                out.append(f"noise: {'; '.join(flags)}")
        if self.constrained is not None and not self.constrained.ok:
            out.append(f"constrained: {self.constrained.verdict}")
        return tuple(out)

    @property
    def go(self) -> bool:
        """True when the (robust, if given) verdict is ``"monotonic"`` and the noise analysis, if any, is ``"ok"``."""
        return not self.go_reasons

    def to_json_dict(self, include_members: bool = False) -> dict:
        """The JSON object of ``nnilc-opt check --json`` (non-finite numbers as ``"inf"``/``"nan"``)."""
        lf, fr = self.lifted, self.frequency
        d = {
            "law": self.law, "N": self.N, "ts": self.ts, "architecture": self.architecture,
            "go": self.go, "go_reasons": list(self.go_reasons),
            "verdict": self.verdict, "verdict_scope": self.verdict_scope,
            "nominal_verdict": self.nominal_verdict, "nominal_reason": self.nominal_reason,
            "robust_verdict": self.robust.verdict if self.robust is not None else None,
            "robust_reason": self.robust.verdict_reason if self.robust is not None else None,
            "noise_verdict": self.noise.verdict if self.noise is not None else None,
            "asymptotic": lf.asymptotic, "spectral_radius": lf.spectral_radius,
            "spectral_radius_method": lf.spectral_radius_method, "spectral_radius_exact": lf.spectral_radius_exact,
            "spectral_radius_upper": lf.spectral_radius_upper,
            "monotonic": lf.monotonic, "lifted_norm": lf.lifted_norm, "rate_bound": lf.lifted_norm,
            "error_map_norm": lf.error_map_norm, "error_monotonic": lf.error_monotonic,
            "frequency_condition": fr.frequency_condition, "frequency_sup": fr.frequency_sup,
            "worst_frequency_hz": fr.worst_frequency_hz, "frequency_margin": fr.frequency_margin,
            "paper_eq14": fr.paper_eq14, "eq14": {"sup_1_minus_LG": fr.eq14_lhs, "sup_inv_Q": fr.eq14_rhs},
            "q_dc_gain": self.q.dc_gain, "q_effective_dc_gain": self.q.effective_dc_gain,
            "q": self.q.to_json_dict(),
            "beta_name": self.beta_name, "beta": self.beta,
            "beta_range": list(self.beta_range) if self.beta_range is not None else None,
            "harte": self.harte.to_json_dict() if self.harte is not None else None,
            "norm_optimal": self.norm_optimal.to_json_dict() if self.norm_optimal is not None else None,
            "lifted": lf.to_json_dict(),
            "robust": self.robust.to_json_dict(include_members) if self.robust is not None else None,
            "noise": self.noise.to_json_dict() if self.noise is not None else None,
            "constrained": self.constrained.to_json_dict() if self.constrained is not None else None,
            "hints": list(self.hints),
            "timings": self.timings,
            "notes": list(self.notes),
        }
        return jsonify(d)
