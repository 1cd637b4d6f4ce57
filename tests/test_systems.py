"""Any linear plant in: ILCProblem from a Rig, python-control and scipy; laws that own their linear form.

Exact algebra (the problem's maps against the rig's, python-control's, scipy's), a law defined in
this file checked with no edit to the checker, and the checker's lifted norm and frequency
condition against an independent dense / python-control computation at N = 500 on actual plants
with a resonance, a delay and an all-pass, with the verdicts compared to simulated campaigns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import scipy.signal as sig

ct = pytest.importorskip("control")

from nnilc_opt.errors import ParameterError, SamplingTimeError, StabilityConfigError  # noqa: E402
from nnilc_opt.laws import (ConstrainedNormOptimalILC, GradientILC, NormOptimalILC, PDTypeILC,  # noqa: E402
                            PlantInversionILC, Update, Workspace)
from nnilc_opt.laws.base import model_loop  # noqa: E402
from nnilc_opt.laws.linear import LinearUpdate, filter_update  # noqa: E402
from nnilc_opt.lifted import LiftedLoop, structural_siso  # noqa: E402
from nnilc_opt.loop import LinearPlant, Schedule, run_campaign  # noqa: E402
from nnilc_opt.plant import rig_preset  # noqa: E402
from nnilc_opt.session import SessionGuard  # noqa: E402
from nnilc_opt.signals import SampledReference  # noqa: E402
from nnilc_opt.stability import check, law_update  # noqa: E402
from nnilc_opt.systems import ILCProblem, zoh  # noqa: E402

RIG = rig_preset("voice-coil", friction="none")
TS = RIG.ts
A = RIG.actuator
#: The voice-coil actuator, V -> mm, continuous (paper Eq. 15 with the default parameters).
P_TF = ct.tf([A.gain * 1000.0], [A.M, A.C, A.Ks])
#: The rig's PI, C(z) = kp + ki/(z - 1) on the error in mm.
C_TF = ct.tf([0.12, 0.5e-3 - 0.12], [1.0, -1.0], TS)


def _maps(problem_or_rig, N=200):
    L = LiftedLoop.from_rig(problem_or_rig, N)
    return np.vstack([L.G.h, L.T_vu.h, L.T_yr.h, L.T_vr.h])


# ----------------------------------------------------------------------------- ZOH and the problem
def test_the_one_zoh_matches_the_actuator_and_python_control():
    Ad, Bd = zoh(*A.continuous_ss()[:2], TS)
    d = A.discretize(TS)
    assert np.array_equal(Ad, d.A) and np.array_equal(Bd, d.B)
    c = ct.c2d(ct.ss(*A.continuous_ss()), TS, "zoh")
    assert np.allclose(Ad, c.A, rtol=1e-12, atol=1e-15) and np.allclose(Bd, c.B, rtol=1e-12, atol=1e-15)
    with pytest.raises(SamplingTimeError, match="dt"):
        zoh(Ad, Bd, 0.0)


@pytest.mark.parametrize("arch", ["serial", "parallel"])
@pytest.mark.parametrize("kind", ["rig", "control-tf", "control-ss", "scipy-lti", "scipy-dlti", "control-discrete-both"])
def test_every_kind_of_system_gives_the_rigs_loop(kind, arch):
    rig = RIG.with_(architecture=arch)
    if kind == "rig":
        p = ILCProblem.from_rig(rig)
    elif kind == "control-tf":
        p = ILCProblem.from_plant_controller(P_TF, rig.controller, TS, arch, rig.v_min, rig.v_max)
    elif kind == "control-ss":
        p = ILCProblem.from_plant_controller(ct.ss(P_TF), rig.controller, TS, arch, rig.v_min, rig.v_max)
    elif kind == "scipy-lti":
        p = ILCProblem.from_plant_controller(sig.lti([A.gain * 1000.0], [A.M, A.C, A.Ks]), rig.controller, TS, arch,
                                             rig.v_min, rig.v_max)
    elif kind == "scipy-dlti":
        Pd = ct.c2d(ct.ss(P_TF), TS)
        p = ILCProblem.from_plant_controller(sig.dlti(Pd.A, Pd.B, Pd.C, Pd.D, dt=TS), C_TF, None, arch, rig.v_min,
                                             rig.v_max)
    else:
        p = ILCProblem.from_plant_controller(ct.c2d(P_TF, TS), C_TF, None, arch, rig.v_min, rig.v_max)
    assert p.dt == TS and p.ts == TS and p.architecture == arch
    assert p.u_unit == ("mm" if arch == "serial" else "V")
    assert np.allclose(_maps(p), _maps(rig), rtol=1e-9, atol=1e-12 * np.max(np.abs(_maps(rig))))


@pytest.mark.parametrize("law", [PlantInversionILC(beta=0.7), NormOptimalILC(), PDTypeILC(), GradientILC(),
                                 ConstrainedNormOptimalILC()], ids=lambda l: l.name)
def test_laws_checker_and_loop_accept_a_python_control_problem(law):
    p = ILCProblem.from_plant_controller(P_TF, RIG.controller, TS, "serial", RIG.v_min, RIG.v_max)
    N = 300
    r = 5.0 * np.sin(2 * np.pi * 2.0 * np.arange(N) * TS)
    rng = np.random.default_rng(1)
    u, e = rng.standard_normal(N), rng.standard_normal(N)
    ws_p, ws_r = law.prepare(p, N), law.prepare(RIG, N)
    if not isinstance(law, ConstrainedNormOptimalILC):
        assert np.allclose(law.update(ws_p, u, e).u, law.update(ws_r, u, e).u, rtol=1e-6, atol=1e-9)
    sched = Schedule.single(SampledReference(r, TS), 4)
    cp = run_campaign(law, p, LinearPlant(p, N), sched)
    cr = run_campaign(law, RIG, LinearPlant(RIG, N), sched)
    for a, b in zip(cp.records, cr.records):
        assert np.allclose(a.trial.y, b.trial.y, rtol=1e-6, atol=1e-8)
    if not isinstance(law, (NormOptimalILC, ConstrainedNormOptimalILC)):  # the NOILC nominal check needs N ~ 1000
        rp, rr = check(p, law, N, noise=None), check(RIG, law, N, noise=None)
        assert abs(rp.lifted_norm - rr.lifted_norm) < 1e-6 * max(1.0, rr.lifted_norm)
        assert abs(rp.frequency_sup - rr.frequency_sup) < 1e-6 and rp.verdict == rr.verdict


def test_from_closed_loops_with_command_maps_equals_plant_and_controller():
    Pd, Cd = ct.c2d(P_TF, TS), C_TF
    Gr, Gu = ct.feedback(Pd * Cd), ct.feedback(Pd, Cd)
    Gvr, Gvu = ct.feedback(Cd, Pd), -ct.feedback(Cd * Pd)  # v = C(r - y) + u  (parallel)
    p = ILCProblem.from_closed_loops(Gr, Gu, None, Gvr, Gvu + 1, architecture="parallel")
    q = ILCProblem.from_plant_controller(Pd, Cd, None, "parallel")
    assert p.has_command
    assert np.allclose(_maps(p), _maps(q), rtol=1e-8, atol=1e-10)
    # the serial loop of the same data: u enters with r through Gr and Gvr
    ps = p.with_architecture("serial")
    assert np.allclose(_maps(ps), _maps(q.with_architecture("serial")), rtol=1e-8, atol=1e-10)
    # the block-diagonal realization is reduced to the channel's own states
    assert LiftedLoop.from_rig(p, 10).siso("y", "u").nx == ct.ss(Gu).nstates


def test_problem_validation_names_the_field():
    p = ILCProblem.from_rig(RIG)
    with pytest.raises(ParameterError, match="problem.v_max"):
        ILCProblem(p.loop, v_min=1.0, v_max=2.0)
    with pytest.raises(ParameterError, match="problem.architecture"):
        ILCProblem(p.loop, architecture="series")
    with pytest.raises(ParameterError, match="plant.D"):
        ILCProblem.from_plant_controller(ct.tf([1.0, 1.0], [1.0, 2.0]), C_TF, TS)
    with pytest.raises(SamplingTimeError, match="controller.dt"):
        ILCProblem.from_plant_controller(ct.c2d(P_TF, TS), ct.tf([1.0], [1.0, -0.5], 2 * TS), TS)
    with pytest.raises(ParameterError, match="SISO"):
        ILCProblem.from_plant_controller(ct.rss(2, 2, 1), C_TF, TS)
    with pytest.raises(ParameterError, match="Rig or an ILCProblem"):
        PlantInversionILC().prepare(ct.ss(P_TF), 10)


def test_frequency_response_follows_python_control():
    p = ILCProblem.from_rig(RIG)
    w = np.array([1.0, 10.0, 100.0])
    fr = p.frequency_response(w)
    ref = ct.ss(*[getattr(p.channel("y", "u"), k) for k in "ABCD"], TS).frequency_response(w)
    assert np.allclose(fr.complex, ref.complex)
    assert np.allclose(p.freqresp_hz(w / (2 * np.pi)), np.ravel(fr.complex))
    assert p.to_control().dt == TS and p.to_control().ninputs == 2


def test_structural_siso_keeps_a_fully_coupled_loop_unchanged():
    ss = RIG.closed_loop()
    a, b = structural_siso(ss, 0, 1), ss.siso(0, 1)
    assert a.nx == b.nx and np.array_equal(a.A, b.A) and np.array_equal(a.B, b.B)


# ----------------------------------------------------------------------------- a law defined here
@dataclass(eq=False)
class ScaledAdvanceWorkspace(Workspace):
    d: int = 1  # relative degree, samples


@dataclass(frozen=True, eq=False)
class ScaledAdvanceILC:
    """A law the checker has never seen: u_{j+1} = u_j + g * e_j advanced by the relative degree, own linear form."""

    g: float = 0.5
    name: str = "scaled-advance"

    def prepare(self, model, N):
        loop = model_loop(model, N)
        return ScaledAdvanceWorkspace(self, model, loop, d=loop.relative_degree(1e-12))

    def _L(self, ws, e):
        out = np.zeros_like(e)
        out[: e.size - ws.d] = self.g * e[ws.d:]
        return out

    def update(self, ws, u, e, trial=None):
        return Update(u + self._L(ws, e))

    def linear_form(self, ws) -> LinearUpdate:
        def rapply(z):
            out = np.zeros_like(z)
            out[ws.d:] = self.g * z[: z.size - ws.d]
            return out

        return filter_update(lambda e: self._L(ws, e), None, rapply=rapply,
                             L_freq=lambda f: self.g * np.exp(2j * np.pi * np.asarray(f) * ws.loop.dt * ws.d),
                             lead=ws.d, causal_L=True, gain=self.g, gain_name="g", name=self.name)


def test_a_law_defined_in_a_test_file_is_checked():
    N = 200
    law = ScaledAdvanceILC(g=0.5)
    rep = check(RIG, law, N, noise=None)
    # dense: T = I - L G on the head block (the last d samples never reach the output)
    ws = law.prepare(RIG, N)
    Gd = ws.loop.G.dense()
    eye = np.eye(N)
    T = np.column_stack([law.update(ws, eye[:, i], -Gd @ eye[:, i]).u for i in range(N)])
    n = N - ws.d
    assert rep.lifted.reduced and rep.lifted.n == n
    assert abs(rep.lifted_norm - np.linalg.norm(T[:n, :n], 2)) < 1e-9
    assert rep.beta_name == "g" and rep.beta == 0.5
    # the same law on a python-control problem
    p = ILCProblem.from_plant_controller(P_TF, RIG.controller, TS)
    assert abs(check(p, law, N, noise=None).lifted_norm - rep.lifted_norm) < 1e-7


def test_a_law_without_a_linear_form_is_refused_clearly():
    @dataclass(frozen=True)
    class Opaque:
        name: str = "opaque"

        def prepare(self, model, N):
            return Workspace(self, model, model_loop(model, N))

        def update(self, ws, u, e, trial=None):
            return Update(u + e)

    with pytest.raises(StabilityConfigError, match="has no linear_form"):
        check(RIG, Opaque(), 50, noise=None)
    with pytest.raises(StabilityConfigError, match="has no linear_form"):
        law_update(Opaque(), None)


# ----------------------------------------------------------------------------- actual plants, N = 500
def _actual(kind: str, p):
    if kind == "resonance":
        w = 2 * np.pi * p
        sys = P_TF * ct.tf([w * w], [1.0, 2 * 0.02 * w, w * w])
    elif kind == "allpass":
        w = 2 * np.pi * p
        sys = P_TF * ct.tf([-1.0 / w, 1.0], [1.0 / w, 1.0])
    else:
        sys = ct.c2d(ct.ss(P_TF), TS) * ct.tf([1.0], [1.0] + [0.0] * p, TS)
    cl_sys = sys if kind == "delay" else ct.c2d(sys, TS, "zoh")
    return (ILCProblem.from_plant_controller(sys, RIG.controller, TS, "serial", RIG.v_min, RIG.v_max,
                                             name=f"{kind}-{p}"), ct.feedback(cl_sys * C_TF))


CASES = [("resonance", 80.0), ("resonance", 150.0), ("delay", 2), ("delay", 5), ("allpass", 100.0), ("allpass", 200.0)]


@pytest.mark.parametrize("kind, p", CASES)
def test_checker_agrees_with_a_dense_computation_and_with_campaigns(kind, p):
    from scipy.optimize import minimize_scalar

    N = 500
    law = PlantInversionILC(beta=0.5)  # the default 4th-order 70 Hz zero-phase Q
    actual, Gcl = _actual(kind, p)
    rep = check(RIG, law, N, plant=actual, noise=None)
    # --- lifted: the dense trial map from the law's own update and python-control's pulse response
    t = np.arange(N) * TS
    h = ct.forced_response(Gcl, T=t, U=np.r_[1.0, np.zeros(N - 1)]).outputs
    Gd = np.array([[h[i - j] if i >= j else 0.0 for j in range(N)] for i in range(N)])
    ws = law.prepare(RIG, N)
    eye = np.eye(N)
    T = np.column_stack([law.update(ws, eye[:, i], -Gd[:, i]).u for i in range(N)])
    assert not rep.lifted.reduced  # zero-phase Q: the full operator
    dense_norm = np.linalg.norm(T, 2)
    assert abs(rep.lifted_norm - dense_norm) < 1e-6 * max(1.0, dense_norm), (rep.lifted_norm, dense_norm)
    # --- frequency: |Q|^2 (1 - beta G/Ghat) from python-control and the Q's coefficients, grid + Brent
    q = law.resolved_q(TS)
    Ghat = ct.feedback(ct.c2d(P_TF, TS, "zoh") * C_TF)

    def mag(f):
        z = np.exp(2j * np.pi * np.atleast_1d(f) * TS)
        qz = np.polyval(q.b, z) / np.polyval(q.a, z) * z ** (len(q.a) - len(q.b))
        return np.abs(np.abs(qz) ** 2 * (1 - 0.5 * Gcl(z) / Ghat(z)))

    f = np.linspace(1e-6, 0.5 / TS, 40001)
    v = mag(f)
    i = int(np.argmax(v))
    res = minimize_scalar(lambda x: -mag(x)[0], bounds=(f[max(i - 1, 0)], f[min(i + 1, f.size - 1)]), method="bounded",
                          options={"xatol": 1e-10})
    sup = max(v[i], -res.fun)
    assert abs(rep.frequency_sup - sup) < 1e-6 * max(1.0, sup), (rep.frequency_sup, sup)
    # --- verdicts against a simulated campaign on the actual plant (increments obey du_{j+1} = T du_j)
    r = 5.0 * np.sin(2 * np.pi * 4.0 * t)
    camp = run_campaign(law, RIG, LinearPlant(actual, N), Schedule.single(SampledReference(r, TS), 30),
                        guard=SessionGuard(on_divergence="continue"))
    st = [rec.status for rec in camp.records]
    n_ok = st.index(next(x for x in st if x != "ok")) if any(x != "ok" for x in st) else len(st)
    assert n_ok >= 6  # the session's own step limit (learned-signal bound) ends the linear part of a divergence
    U = np.array([rec.trial.u for rec in camp.records[:n_ok]])
    du = np.linalg.norm(np.diff(U, axis=0), axis=1)
    ratios = du[1:] / du[:-1]
    if rep.verdict == "monotonic":
        assert rep.lifted_norm < 1 and np.all(ratios <= rep.lifted_norm + 1e-9) and n_ok == len(st)
    elif rep.verdict == "divergent":
        assert rep.spectral_radius > 1 and du[-1] > 3 * du[0]
    else:  # not certified either way: the lifted norm says the increments may grow, and they do
        assert rep.lifted_norm > 1 and np.any(ratios > 1)
