r"""The entry points: :func:`check` (a model, a law, ``N``) and :func:`check_operators` (primitive objects).

Both prepare the law's :class:`~nnilc_opt.laws.linear.LinearUpdate`, run the lifted, frequency,
norm-optimal, robust and noise analyses of this package on it and return a
:class:`~nnilc_opt.stability.report.StabilityReport`.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Literal

import numpy as np

from ..errors import StabilityConfigError
from ..laws.linear import LearningFilter, LinearUpdate, filter_update, scaled_update
from ..lifted import LiftedLoop, ToeplitzOperator, markov_parameters
from ..plant import DiscreteSS, Rig, freqresp
from ._common import as_float, as_int, check_ts
from .frequency import frequency_analysis, gain_interval, harte_condition, q_sanity
from .lifted import lifted_analysis
from .noise import NoiseModel, noise_analysis
from .norm_optimal import noilc_analysis, noilc_nominal_lifted
from .operators import as_qfilter, law_q, law_update, linear_workspace
from .report import ConstrainedGuarantee, StabilityReport
from .robust import UncertaintySet, butterworth_family, robust_analysis

__all__ = ["check", "check_config", "check_operators", "source_rig"]


def _assemble(*, name, N, ts, arch, upd, model_sys, G_true, G_freq, base_rig, uncertainty, reference_hz, n_freq,
              spectrum_k, dense_max_n, lifted_top_k, beta_search, seed, lanczos_m, make_update, harte_inverse,
              noilc_nominal, constrained, extra_notes=(), q_family=None, noise=None, reference=None) -> StabilityReport:
    t0 = time.perf_counter()
    timings: dict = {}
    notes = list(extra_notes) + list(upd.notes)
    nr = None
    if upd.noilc is not None:
        we, wdu, wu = upd.noilc
        nr = noilc_analysis(G_true if noilc_nominal else ToeplitzOperator(markov_parameters(model_sys, N), ts),
                            we, wdu, wu, constrained=constrained, seed=seed)
    t1 = time.perf_counter()
    lifted = noilc_nominal_lifted(G_true, upd, nr, spectrum_k, seed) if upd.noilc is not None and noilc_nominal \
        else None
    if lifted is None:
        lifted = lifted_analysis(G_true, upd, spectrum_k=spectrum_k, dense_max_n=dense_max_n, seed=seed,
                                 lanczos_m=lanczos_m)
    timings["lifted_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    fr = frequency_analysis(G_freq, upd, ts, n_freq=n_freq)
    qs = q_sanity(upd.q, upd, G_freq, ts, reference_hz)
    timings["frequency_s"] = time.perf_counter() - t2
    beta_rng = None
    harte = None
    if upd.gain:
        delta = fr.L * fr.G / upd.gain
        beta_rng = gain_interval(delta, np.abs(fr.Q))
        if harte_inverse:
            harte = harte_condition(delta, upd.gain, fr.freqs_hz)
    rob = None
    if uncertainty is not None:
        t3 = time.perf_counter()
        rob = robust_analysis(model_sys, base_rig, upd, N, uncertainty, n_freq=n_freq, lifted_top_k=lifted_top_k,
                      beta_search=beta_search, spectrum_k=spectrum_k, seed=seed, lanczos_m=lanczos_m,
                      make_update=make_update, q_family=q_family)
        timings["robust_s"] = time.perf_counter() - t3
    nz = None
    if noise is not None and base_rig is not None:
        t4 = time.perf_counter()
        nz = noise_analysis(base_rig, upd, N, noise, reference=reference)
        timings["noise_s"] = time.perf_counter() - t4
    # cross-notes: lifted vs frequency
    if fr.paper_eq14 and not fr.frequency_condition:
        notes.append(f"paper Eq. 14 holds (sup|1-LG| = {fr.eq14_lhs:.4g} < sup|1/Q| = {fr.eq14_rhs:.4g}) but the pointwise "
                     f"condition fails at {fr.worst_frequency_hz:.4g} Hz (|Q(1-LG)| = {fr.frequency_sup:.4g}): Eq. 14 "
                     "compares two suprema at different frequencies and does not guarantee convergence")
    if lifted.asymptotic and not lifted.monotonic:
        notes.append(f"asymptotically convergent (rho = {lifted.spectral_radius:.4g}) but not monotonic "
                     f"(||T|| = {lifted.lifted_norm:.4g}): the error can grow over many trials before it decays "
                     "(transient growth, Longman 2000)")
    if not upd.causal_A:
        notes.append("zero-phase / non-causal operators: the frequency condition neglects the trial's end effects; the "
                     "lifted norm is the exact finite-horizon value")
    notes += list(lifted.notes) + list(qs.notes)
    timings["total_s"] = time.perf_counter() - t0
    return StabilityReport(law=name, N=N, ts=ts, architecture=arch, lifted=lifted, frequency=fr, q=qs,
                           beta_name=upd.gain_name, beta=upd.gain, beta_range=beta_rng, harte=harte, norm_optimal=nr,
                           robust=rob, timings=timings, notes=tuple(notes), noise=nz)


def check_operators(G: DiscreteSS, L: LearningFilter | LinearUpdate, Q: Any = None, N: int = 1000, *,
                    plant: DiscreteSS | None = None, reference_hz: float = 0.5, n_freq: int = 2048,
                    spectrum_k: int = 10, dense_max_n: int = 600, seed: int = 0, lanczos_m: int = 160) -> StabilityReport:
    r"""The conditions for primitive objects: a learned-signal-to-output system, a learning filter, a Q.

    Parameters
    ----------
    G : DiscreteSS
        SISO map from learned signal to output of the (nominal) loop, e.g.
        ``LiftedLoop.siso("y", "u")``.
    L : LearningFilter or LinearUpdate
        A proper causal learning filter (with an advance ``lead``) or a ready update.
    Q : QFilter, (b, a), (b, a, zero_phase) or None
        Ignored when ``L`` is a :class:`LinearUpdate`.
    N : int
        Trial length (samples).
    plant : DiscreteSS, optional
        The true learned-signal-to-output system (default ``G``).

    Raises
    ------
    SamplingTimeError
        ``L``, ``Q`` or ``plant`` sampled differently from ``G``.
    StabilityConfigError
        Unstable or improper Q, non-proper L, gain <= 0, an unstable ``G``.
    """
    if not isinstance(G, DiscreteSS):
        raise StabilityConfigError(f"G: expected a DiscreteSS (learned signal -> output), got {type(G).__name__}")
    N = as_int("N", N, 2)
    ts = G.dt
    true = plant if plant is not None else G
    if not isinstance(true, DiscreteSS):
        raise StabilityConfigError(f"plant: expected a DiscreteSS, got {type(true).__name__}")
    check_ts("plant.dt", true.dt, ts)
    for s, nm in ((G, "G"), (true, "plant")):
        if s.nx and np.max(np.abs(s.poles())) >= 1.0:
            raise StabilityConfigError(f"{nm}: the feedback loop is unstable (largest pole modulus "
                                       f"{np.max(np.abs(s.poles())):.6g}); ILC needs a stable loop")
    if isinstance(L, LinearUpdate):
        upd = L
        make = None
    elif isinstance(L, LearningFilter):
        check_ts("L.ts", L.ts, ts)
        q = as_qfilter(Q, ts)
        upd = filter_update(L, q)
        make = (lambda b, up=upd: scaled_update(up, b))
    else:
        raise StabilityConfigError(f"L: expected a LearningFilter or LinearUpdate, got {type(L).__name__}")
    Gt = ToeplitzOperator(markov_parameters(true, N), ts)
    return _assemble(name=upd.name, N=N, ts=ts, arch="-", upd=upd, model_sys=G, G_true=Gt,
                     G_freq=lambda f: freqresp(true, f), base_rig=None, uncertainty=None, reference_hz=reference_hz,
                     n_freq=n_freq, spectrum_k=spectrum_k, dense_max_n=dense_max_n, lifted_top_k=0,
                     beta_search="frequency", seed=seed, lanczos_m=lanczos_m, make_update=make, harte_inverse=False,
                     noilc_nominal=False, constrained=False)


def source_rig(plant) -> Rig | None:
    """The :class:`~nnilc_opt.plant.Rig` behind a plant: the plant itself, or an ILCProblem's ``rig`` (in the
    problem's architecture) when that rig's closed loop is the problem's loop; else ``None``.

    The uncertainty set perturbs the rig's actuator and the noise analysis needs the rig's sensor path, so
    both run on any plant with such a rig (:meth:`~nnilc_opt.systems.ILCProblem.from_rig`); a problem built
    from transfer functions or closed loops has none.
    """
    if isinstance(plant, Rig):
        return plant
    rig = getattr(plant, "rig", None)
    if not isinstance(rig, Rig):
        return None
    arch = plant.architecture
    loop = rig.closed_loop(arch)
    ours = plant.loop
    if any(getattr(loop, k).shape != getattr(ours, k).shape or not np.allclose(getattr(loop, k), getattr(ours, k),
                                                                                rtol=1e-12, atol=0.0)
           for k in ("A", "B", "C", "D")) or abs(loop.dt - ours.dt) > 1e-12 * ours.dt:
        return None
    return rig if rig.architecture == arch else rig.with_(architecture=arch)


def check(model: "Rig | ILCProblem", law, N: int, *, uncertainty: UncertaintySet | None = None,
          plant: "Rig | ILCProblem | None" = None,
          q: Any = None, reference_hz: float = 0.5, n_freq: int = 2048, spectrum_k: int = 10, dense_max_n: int = 600,
          lifted_top_k: int = 2, beta_search: Literal["frequency", "lifted"] = "frequency", seed: int = 0,
          lanczos_m: int = 160, noise: "NoiseModel | Literal['rig'] | None" = "rig",
          reference: np.ndarray | None = None) -> StabilityReport:
    r"""Every convergence condition of a configured ILC loop.

    The law is prepared on ``model`` with ``law.prepare(model, N)`` and the check uses the
    law's own learning operator and Q-filter, so it reflects exactly what runs.

    Parameters
    ----------
    model : Rig or ILCProblem
        The nominal model the law knows (its architecture and closed loop define ``G``); an
        :class:`~nnilc_opt.systems.ILCProblem` is any linear loop (python-control, scipy).
    law : ILC law or LearningFilter
        Any law with ``prepare`` and ``linear_form`` (:mod:`nnilc_opt.laws`, or one defined
        elsewhere), or a custom :class:`LearningFilter` (then ``q`` is its Q).
    N : int
        Trial length in samples (6 s at 1 kHz: 6000).
    uncertainty : UncertaintySet, optional
        Robustness over a set of true plants around ``plant`` (or ``model``): a Rig, or an ILCProblem
        with the rig it was built from (see :func:`source_rig`).
    plant : Rig or ILCProblem, optional
        The true plant (default: ``model``); same ``ts`` and architecture.
    q : QFilter, (b, a) or None
        Only with a :class:`LearningFilter` law.
    reference_hz : float
        Frequency at which the converged-error gain of Q is reported.
    n_freq : int
        Frequency grid points on [0, Nyquist] (maxima refined by Brent).
    spectrum_k : int
        Top singular values kept for the spectrum plot.
    dense_max_n : int
        Dense cross-check (``np.linalg.eigvals``, 2-norm) when the analysed size is at most this.
    lifted_top_k : int
        Members of the uncertainty set evaluated in the lifted domain (the worst by frequency sup).
    beta_search : {"frequency", "lifted"}
        ``"lifted"`` adds a bisection of the largest gain with :math:`\|\bar T\| < 1` over those members.
    seed : int
        Seed of the Krylov starting vectors (results are deterministic).
    noise : NoiseModel, "rig" or None
        Sensor noise for :func:`noise_analysis` on the true plant: ``"rig"`` (default) takes
        the true plant's sensor (noise std and ADC step, noise inside the feedback loop);
        skipped when that noise is zero or with ``None``.
    reference : array_like, optional
        The trial's reference (``N`` samples): the noise analysis then adds the noise-free
        converged error and command, and compares the noise floor with the error removed.

    Returns
    -------
    StabilityReport

    Raises
    ------
    SamplingTimeError
        ``plant.ts``, ``law.q.ts`` or ``L.ts`` differ from ``model.ts``.
    StabilityConfigError
        Unstable or improper Q, non-proper L, gain <= 0, unsupported law, mismatched
        architectures, an unstable nominal feedback loop, ``q`` given with a law that has its own.
    ParameterError
        From the law itself (e.g. ``PlantInversionILC(beta=0)``).

    Examples
    --------
    >>> from nnilc_opt.plant import rig_preset
    >>> from nnilc_opt.laws import PlantInversionILC
    >>> rep = check(rig_preset("voice-coil", friction="none"), PlantInversionILC(beta=0.8, q=None), 500)
    >>> rep.monotonic, round(rep.lifted_norm, 6)
    (True, 0.2)
    """
    from ..systems import ILCProblem

    if not isinstance(model, (Rig, ILCProblem)):
        raise StabilityConfigError(f"model: expected a Rig or an ILCProblem, got {type(model).__name__}")
    N = as_int("N", N, 2)
    true_rig = plant if plant is not None else model
    if not isinstance(true_rig, (Rig, ILCProblem)):
        raise StabilityConfigError(f"plant: expected a Rig or an ILCProblem, got {type(true_rig).__name__}")
    check_ts("plant.ts", true_rig.ts, model.ts)
    if true_rig.architecture != model.architecture:
        raise StabilityConfigError(f"plant.architecture: expected the model's {model.architecture!r}, got "
                                   f"{true_rig.architecture!r}")
    if uncertainty is not None and not isinstance(uncertainty, UncertaintySet):
        raise StabilityConfigError(f"uncertainty: expected an UncertaintySet, got {type(uncertainty).__name__}")
    plant_rig = source_rig(true_rig)
    if uncertainty is not None and plant_rig is None:
        raise StabilityConfigError("uncertainty: the uncertainty set perturbs a Rig's actuator; this ILCProblem has no "
                                   "rig whose closed loop is its loop (ILCProblem.from_rig has one): check each member "
                                   "as plant= instead")
    if beta_search not in ("frequency", "lifted"):
        raise StabilityConfigError(f"beta_search: expected 'frequency' or 'lifted', got {beta_search!r}")
    as_float("reference_hz", reference_hz, lo=0.0, hi=0.5 / model.ts)
    model_sys = LiftedLoop.from_rig(model, N).siso("y", "u")
    if model_sys.nx and np.max(np.abs(model_sys.poles())) >= 1.0:
        raise StabilityConfigError(f"model: the nominal feedback loop is unstable (largest pole modulus "
                                   f"{np.max(np.abs(model_sys.poles())):.6g}); ILC needs a stable loop")
    true_sys = model_sys if true_rig is model else LiftedLoop.from_rig(true_rig, N).siso("y", "u")
    if true_sys.nx and np.max(np.abs(true_sys.poles())) >= 1.0:
        raise StabilityConfigError(f"plant: the feedback loop is unstable (largest pole modulus "
                                   f"{np.max(np.abs(true_sys.poles())):.6g})")
    if isinstance(law, LearningFilter):
        check_ts("L.ts", law.ts, model.ts)
        qf = as_qfilter(q, model.ts)
        upd = filter_update(law, qf)
        name = law.name
    else:
        if q is not None:
            raise StabilityConfigError("q: only with a LearningFilter law; the ILC laws carry their own Q (law.q)")
        lq = law_q(law, ts=model.ts)
        if lq is not None:
            as_qfilter(lq, model.ts, where=f"{type(law).__name__}.q")
        if not hasattr(law, "prepare"):
            raise StabilityConfigError(f"law: expected an ILC law with prepare(model, N), got {type(law).__name__}")
        if not callable(getattr(law, "linear_form", None)):
            law_update(law, None)  # raises the missing-linear-form error before any preparation
        upd = law_update(law, linear_workspace(law, model, N))
        name = getattr(law, "name", type(law).__name__)
    make = (lambda b, up=upd: scaled_update(up, b)) if upd.gain else None
    G_true = ToeplitzOperator(markov_parameters(true_sys, N), model.ts)
    noilc_nominal = upd.noilc is not None and true_rig is model
    extra = []
    fr_model = getattr(model, "friction", None)
    if fr_model is not None and fr_model.__class__.__name__ != "NoFriction":
        extra.append("the analysis is linear: friction and saturation of the rig are not part of G (noise: see noise)")
    if isinstance(noise, str):
        if noise != "rig":
            raise StabilityConfigError(f"noise: expected a NoiseModel, 'rig' or None, got {noise!r}")
        sensor = getattr(true_rig, "sensor", None)
        nm = NoiseModel.from_sensor(sensor, in_loop=True) if sensor is not None else None
        noise = nm if nm is not None and nm.variance_mm2 > 0 else None
    elif noise is not None and not isinstance(noise, NoiseModel):
        raise StabilityConfigError(f"noise: expected a NoiseModel, 'rig' or None, got {type(noise).__name__}")
    noise_rig = plant_rig
    if noise is not None and noise_rig is None:
        extra.append("noise analysis skipped: the plant is an ILCProblem without the rig that defines its noise path")
        noise = None
    if reference is not None:
        reference = np.asarray(reference, dtype=float).reshape(-1)
        if reference.size != N or not np.all(np.isfinite(reference)):
            raise StabilityConfigError(f"reference: expected {N} finite samples, got {reference.size}")
    q_family = None
    if not isinstance(law, LearningFilter) and hasattr(law, "q"):
        q_family = butterworth_family(upd.q, model.ts)
    report = _assemble(name=name, N=N, ts=model.ts, arch=model.architecture, upd=upd, model_sys=model_sys, G_true=G_true,
                     G_freq=lambda f: freqresp(true_sys, f), base_rig=plant_rig,
                     uncertainty=uncertainty,
                     reference_hz=reference_hz, n_freq=n_freq, spectrum_k=spectrum_k, dense_max_n=dense_max_n,
                     lifted_top_k=lifted_top_k, beta_search=beta_search, seed=seed, lanczos_m=lanczos_m,
                     make_update=make, harte_inverse=upd.inverse_based, noilc_nominal=noilc_nominal,
                     constrained=upd.constrained, extra_notes=extra, q_family=q_family, noise=noise, reference=reference)
    hints = _nmp_hints(law, model_sys, report)
    if hints:
        report = dataclasses.replace(report, hints=hints)
    if upd.constrained and hasattr(law, "prior_margin"):
        report = dataclasses.replace(report, constrained=constrained_guarantee(law, model, true_rig, plant_rig,
                                                                               reference, report.noise))
    return report


def _nmp_hints(law, model_sys: DiscreteSS, report) -> tuple:
    """Why plant inversion of a non-minimum-phase loop may fail the lifted test though the frequency test holds."""
    if not hasattr(law, "inversion") or report.nominal_verdict == "monotonic" or not model_sys.nx:
        return ()
    from scipy.signal import ss2tf

    num, _ = ss2tf(model_sys.A, model_sys.B, model_sys.C, model_sys.D)
    num = np.trim_zeros(np.real_if_close(np.asarray(num).reshape(-1)), "f")
    if num.size < 2:
        return ()
    z = np.roots(num)
    out = z[np.abs(z) > 1.0 + 1e-9]
    if not out.size:
        return ()
    return (f"the loop from u to y has {out.size} non-minimum-phase zero(s) (largest |z| = {np.max(np.abs(out)):.4g}): "
            f"plant inversion ({law.inversion!r}) inverts that part anticausally and truncates it at the trial's ends, "
            "so the lifted norm can exceed the frequency condition; norm-optimal ILC (law.type = \"noilc\") needs no "
            "inverse, or use inversion = \"zpetc\" with a longer trial",)


def constrained_guarantee(law, model, true_rig, plant_rig, reference, noise) -> ConstrainedGuarantee:
    """The :class:`~nnilc_opt.stability.report.ConstrainedGuarantee` of a constrained law on the task.

    The band is the law's limits (default: the tighter of the model's and the plant's) less its
    prior margin; the feedback-alone command is the linear loop's ``v`` for ``u = 0`` on the
    reference (:meth:`~nnilc_opt.plant.DiscreteSS.simulate` of the closed loop's ``r -> v``).
    """
    lo = max(model.v_min, true_rig.v_min) if law.v_min is None else law.v_min
    hi = min(model.v_max, true_rig.v_max) if law.v_max is None else law.v_max
    m = float(law.prior_margin(model, lo, hi))
    rng = None
    if reference is not None and plant_rig is not None:
        v0 = plant_rig.closed_loop().siso(1, 0).simulate(reference)
        rng = (float(np.min(v0)), float(np.max(v0)))
    peak = None if noise is None or noise.v_det_max_V is None else float(noise.v_det_max_V)
    return ConstrainedGuarantee(band=(lo + m, hi - m), limits=(lo, hi), margin_V=m, v0_range_V=rng,
                                unconstrained_peak_V=peak)


def check_config(cfg, variant: str | None = None, N: int | None = None, robust: bool = True):
    """The stability check of one variant of a run configuration (``[stability]`` table optional).

    ``cfg.stability`` (the ``[stability]`` table, typed and validated by :mod:`nnilc_opt.config`) gives
    the uncertainty set (see ``docs/stability.md``) and ``N``; ``N`` defaults to the task's trial
    length (6000 when the config has no task).
    """
    from ..errors import ConfigError

    v = cfg.variants[0] if variant is None else next((x for x in cfg.variants if x.name == variant), None)
    if v is None:
        raise ConfigError(f"--variant: {variant!r} is not in the configuration ({[x.name for x in cfg.variants]})")
    st = cfg.stability
    if N is None:
        N = st.N if st.N is not None else cfg.N if cfg.schedule is not None else 6000
    unc = UncertaintySet.from_mapping(st.uncertainty) if robust else None
    f_ref = 0.5
    r = None
    if cfg.schedule is not None:
        ref0 = cfg.schedule.segments[0][0]
        f_ref = float(getattr(ref0, "frequency_hz", 0.5))
        r = ref0.samples(cfg.model.ts)
        if r.size != N:
            r = None  # --N differs from the task's trial length: the noise analysis runs without the reference
    return check(cfg.model, v.law, N, uncertainty=unc, plant=cfg.plant, reference_hz=f_ref, reference=r)
