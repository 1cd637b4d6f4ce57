"""Identification of the common lab loop (identify_loop, the frequency response, the [rig] table, the CLI).

Two rigs that are not the voice coil, simulated with sensor noise by the kernel:

* (a) a DC-motor-like axis at 2 kHz: rigid body M = 0.05 kg, C = 5 N s/m, Ks = 0, gain 2 N/V, static
  (Coulomb) friction 0.2 N, behind a first-order electrical pole (tau = 1 ms, ZOH), with a PID
  (integrator + filtered derivative, the contract's discretization);
* (b) a two-mass-like stage at 500 Hz: M = 2 kg, C = 15 N s/m, Ks = 300 N/m, gain 20 N/V, Coulomb
  friction 2 N, behind a 40 Hz resonance (zeta = 0.05, ZOH of wr^2/(s^2 + 2 zeta wr s + wr^2)), with a
  PI + lead controller.

References: a multisine and smooth sines at two amplitudes. The trials are simulated with sub-steps of
about 8 us (:func:`_sim_options`): the static-friction integrator's error at the default 8 sub-steps of
a 2 kHz sample is a 0.2-0.3 % bias in M, larger than the intervals.
"""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest
import scipy.signal

from nnilc_opt.errors import NnilcError, ParameterError, SamplingTimeError, SignalError
from nnilc_opt.friction import NoFriction, StaticFriction
from nnilc_opt.plant import Actuator, Controller, DiscreteSS, Rig, Sensor, rig_preset
from nnilc_opt.rig.identify.frf import loop_frf, steady_period
from nnilc_opt.rig.identify.loop import (LoopTrial, default_cutoff_hz, effective_command, identify_loop, pid_gains,
                                         trials_to_log)
from nnilc_opt.signals import Reference
from nnilc_opt.sim import SimOptions, simulate_trial



def _sim_options(rig: Rig) -> SimOptions:
    """About 8 us sub-steps (64 at 2 kHz, 256 at 500 Hz): the static-friction integrator's error is a
    bias in M of about 0.2 % at 60 us (the default 8 sub-steps at 2 kHz), 0.01 % at 8 us."""
    return SimOptions(substeps=int(round(rig.ts / 7.8125e-6)))


def _pid(kp, ki, kd, tf, ts):
    """The contract's PID: I+ = I + ki ts e, D(z) = kd (z-1)/((tf+ts) z - tf); states (I, derivative filter)."""
    a = tf / (tf + ts)
    g = kd / (tf + ts)
    B = (ki * ts, 1.0)
    return Controller(((1.0, 0.0), (0.0, a)), B, tuple(-b for b in B), (1.0, g * (a - 1.0)), kp + g, -(kp + g), ts,
                      integrator=0, name="pid")


def _pi_lead(kp, ki, z0, p0, ts):
    """(kp + ki ts/(z-1)) (z - z0)/(z - p0); states (I, lead)."""
    B = (ki * ts, kp)
    return Controller(((1.0, 0.0), (1.0, p0)), B, tuple(-b for b in B), (1.0, p0 - z0), kp, -kp, ts, integrator=0,
                      name="pi-lead")


def rig_a(noise_mm=0.005) -> Rig:
    ts = 5e-4
    e = math.exp(-ts / 1e-3)
    return Rig(actuator=Actuator(M=0.05, C=5.0, Ks=0.0, gain=2.0),
               friction=StaticFriction(Fc=0.2, Fs=0.2, vs=1e-3, Fv=0.0, v_eps=1e-4),
               controller=_pid(0.6, 10.0, 0.005, 0.5e-3, ts), sensor=Sensor(noise_std_mm=noise_mm, bits=0),
               v_min=-10.0, v_max=10.0, ts=ts, name="dc-motor", series=((1.0 - e,), (1.0, -e)))


def rig_b(noise_mm=0.005) -> Rig:
    ts = 2e-3
    wr, zeta = 2 * math.pi * 40.0, 0.05
    num, den, _ = scipy.signal.cont2discrete(([wr ** 2], [1.0, 2 * zeta * wr, wr ** 2]), ts, method="zoh")
    num = np.trim_zeros(np.ravel(num), "f")
    return Rig(actuator=Actuator(M=2.0, C=15.0, Ks=300.0, gain=20.0),
               friction=StaticFriction(Fc=2.0, Fs=2.0, vs=1e-3, Fv=0.0, v_eps=1e-4),
               controller=_pi_lead(0.5, 2.0, 0.95, 0.7, ts), sensor=Sensor(noise_std_mm=noise_mm, bits=0),
               v_min=-10.0, v_max=10.0, ts=ts, name="two-mass", series=(tuple(num), tuple(den)))


REFS_A = (Reference(kind="multisine", components=((1, 8.0), (3, 4.0), (7, 2.0), (13, 1.0), (23, 0.4)), duration_s=5),
          Reference(kind="smooth-sine", frequency_hz=2, amplitude_mm=3.0, duration_s=3),
          Reference(kind="smooth-sine", frequency_hz=5, amplitude_mm=8.0, duration_s=3))
REFS_B = (Reference(kind="multisine", components=((0.5, 5.0), (1.5, 3.0), (3.5, 1.0), (6.5, 0.5), (11.5, 0.2)),
                    duration_s=10),
          Reference(kind="smooth-sine", frequency_hz=1, amplitude_mm=3.0, duration_s=4),
          Reference(kind="smooth-sine", frequency_hz=2.5, amplitude_mm=6.0, duration_s=4))


def _simulate(rig, refs, seed):
    return [simulate_trial(rig, r.samples(rig.ts), seed=seed + i, options=_sim_options(rig))
            for i, r in enumerate(refs)]


@pytest.fixture(scope="module")
def trials_a():
    return _simulate(rig_a(), REFS_A, 100)


@pytest.fixture(scope="module")
def trials_b():
    return _simulate(rig_b(), REFS_B, 200)


def _wrong_base(rig: Rig) -> Rig:
    """The user's base: right controller, series, ts and gain; body and friction guessed wrong."""
    a = rig.actuator
    return rig.with_(actuator=Actuator(M=1.7 * a.M, C=0.4 * a.C, Ks=0.0, gain=a.gain), friction=NoFriction())


def _check(res, rig, names):
    a, f = rig.actuator, rig.friction
    truth = {"M": a.M, "C": a.C, "Ks": a.Ks, "Fc": f.Fc}
    for n in names:
        assert res.params[n] == pytest.approx(truth[n], rel=0.05), n
    for n in ("M", "Fc"):
        lo, hi = res.ci95[n]
        assert lo <= truth[n] <= hi, (n, res.params[n], res.ci95[n])
    return truth


# ----------------------------------------------------------------------------------------------
# accuracy
# ----------------------------------------------------------------------------------------------
def test_dc_motor_pid_2khz(trials_a):
    rig = rig_a()
    res = identify_loop(trials_a, _wrong_base(rig), friction="static")
    assert res.method == "IDIM-IV" and res.iv_iterations >= 1
    _check(res, rig, ("M", "C", "Fc"))
    lo, hi = res.ci95["Ks"]
    assert abs(res.params["Ks"]) < 0.5 and hi - lo < 1.0      # N/m: nothing next to M w^2 ~ 100 N/m at 7 Hz
    assert res.params["gain"] == 2.0 and "gain" not in res.ci95
    assert res.cutoff_hz == default_cutoff_hz(rig.ts) == 100.0
    assert set(res.command_source) == {"logged"}
    assert res.rig.series == rig.series and res.rig.controller == rig.controller
    assert isinstance(res.rig.friction, StaticFriction) and res.rig.friction.Fv == 0.0
    assert "M" in res.summary() and "95 % CI" in res.summary()


def test_two_mass_pi_lead_500hz(trials_b):
    rig = rig_b()
    res = identify_loop(trials_b, _wrong_base(rig), friction="static")
    assert res.method == "IDIM-IV"
    _check(res, rig, ("M", "C", "Ks", "Fc"))
    assert res.cutoff_hz == 25.0


def test_iv_removes_the_closed_loop_noise_bias_of_ls():
    rig = rig_a(noise_mm=0.05)                  # 50 um: the PID feeds the noise into the force
    res = identify_loop(_simulate(rig, REFS_A, 500), rig, friction="static", frf=False)
    assert res.ls_params["M"] < 0.9 * 0.05      # LS: the noise in the acceleration column and in the force correlate
    assert res.method == "IDIM-IV"
    assert res.params["M"] == pytest.approx(0.05, rel=0.02)
    assert res.params["Fc"] == pytest.approx(0.2, rel=0.02)


def test_intervals_are_corrected_for_autocorrelation(trials_b):
    res = identify_loop(trials_b, rig_b(), friction="static")
    # the filtered closed-loop residual is coloured: the corrected std differs from the textbook one
    assert any(abs(res.std[n] / res.naive_std[n] - 1.0) > 0.2 for n in res.std)
    for n, (lo, hi) in res.ci95.items():
        assert hi - lo == pytest.approx(2 * 1.959963984540054 * res.std[n], rel=1e-9)
        assert res.rel_std[n] == pytest.approx(res.std[n] / abs(res.params[n]), rel=1e-12)


def test_delay_is_accounted_for():
    rig = rig_a().with_(delay_samples=2)        # the actuator gets the command of 1 ms before
    trials = _simulate(rig, REFS_A[:2], 400)
    res = identify_loop(trials, rig.with_(actuator=Actuator(M=0.1, C=1.0, Ks=0.0, gain=2.0)), friction="static",
                        iv_iterations=1, frf=False)
    for n, v in (("M", 0.05), ("C", 5.0), ("Fc", 0.2)):
        assert res.params[n] == pytest.approx(v, rel=0.05), n
    blind = identify_loop(trials, rig.with_(delay_samples=0), friction="static", iv_iterations=0, frf=False)
    assert abs(blind.params["C"] / 5.0 - 1.0) > 3 * abs(res.params["C"] / 5.0 - 1.0)   # ignoring it biases C


def test_command_reconstructed_from_r_and_y_agrees(trials_a):
    rig = rig_a()
    full = identify_loop(trials_a, rig, friction="static", iv_iterations=0, frf=False)
    bare = identify_loop([(t.r, t.y) for t in trials_a], rig, friction="static", iv_iterations=0, frf=False)
    req = identify_loop([{"r": t.r, "y": t.y, "v_requested": t.v} for t in trials_a], rig, friction="static",
                        iv_iterations=0, frf=False)
    assert set(bare.command_source) == {"reconstructed from r and y"}
    assert set(req.command_source) == {"requested, clipped"}
    for n in ("M", "C", "Fc"):   # the controller reproduces the logged command up to float rounding
        assert bare.params[n] == pytest.approx(full.params[n], rel=1e-6)
        assert req.params[n] == pytest.approx(full.params[n], rel=1e-6)


def test_gain_fitted_with_mass_fixed(trials_b):
    rig = rig_b()
    base = rig.with_(actuator=Actuator(M=2.0, C=5.0, Ks=0.0, gain=12.0))
    res = identify_loop(trials_b, base, friction="static", gain_known=False)
    assert "M" not in res.ci95 and res.params["M"] == 2.0
    assert res.params["gain"] == pytest.approx(20.0, rel=0.05)
    assert res.params["Fc"] == pytest.approx(2.0, rel=0.05)
    assert any("not separately identifiable" in w for w in res.warnings)


def test_friction_kinds_and_fixed_body(trials_b):
    rig = rig_b()
    res = identify_loop(trials_b, rig, friction="coulomb", fit=("M",), iv_iterations=1, frf=False)
    assert set(res.ci95) == {"M", "Fc"} and res.params["C"] == 15.0 and res.params["Ks"] == 300.0
    assert res.params["M"] == pytest.approx(2.0, rel=0.05) and res.params["Fc"] == pytest.approx(2.0, rel=0.05)
    none = identify_loop(trials_b, rig, friction="none", iv_iterations=0, frf=False)
    assert isinstance(none.rig.friction, NoFriction) and "Fc" not in none.params


def test_stribeck_levels():
    rig = rig_a().with_(friction=StaticFriction(Fc=0.2, Fs=0.35, vs=5e-3, Fv=0.0, v_eps=1e-4))
    trials = _simulate(rig, REFS_A, 300)
    res = identify_loop(trials, rig, friction="stribeck", iv_iterations=1, frf=False)
    assert res.params["Fc"] == pytest.approx(0.2, rel=0.05)
    assert res.params["M"] == pytest.approx(0.05, rel=0.05)
    assert 2.5e-3 < res.params["vs"] < 1e-2
    # the hump lives below a few vs, mostly in the samples left out near reversals: loosely determined
    lo, hi = res.ci95["Fs"]
    assert res.params["Fc"] < res.params["Fs"] and lo < hi
    assert "vs" in res.fitted and "vs" not in res.ci95


# ----------------------------------------------------------------------------------------------
# frequency response
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("make,refs", [(rig_a, REFS_A), (rig_b, REFS_B)], ids=["dc-motor", "two-mass"])
def test_frf_matches_the_true_plant_within_its_band(make, refs):
    rig = make(noise_mm=0.01).with_(friction=NoFriction())    # linear: the plant is the truth of the ratio
    tr = simulate_trial(rig, refs[0].samples(rig.ts), seed=7)
    fr = loop_frf([LoopTrial(tr.r, tr.y)], [tr.v_applied], rig.ts, model=rig.plant())
    freqs = sorted(f for f, _ in refs[0].components)
    assert fr.freqs_hz.tolist() == pytest.approx(freqs)
    assert fr.periods >= 3
    assert np.all(fr.band > 0)
    assert np.all(fr.within_band(4.0)), np.abs(fr.G - fr.model_G) / fr.band
    assert np.median(np.abs(fr.G - fr.model_G) / fr.band) < 2.5


def test_frf_of_the_identification_carries_the_model(trials_b, tmp_path):
    res = identify_loop(trials_b, rig_b(), friction="static")
    fr = res.frf
    assert fr is not None and fr.trials == (0,)
    assert fr.model_G == pytest.approx(res.rig.plant().freqresp(fr.freqs_hz))
    assert fr.freqs_hz.tolist() == pytest.approx([0.5, 1.5, 3.5, 6.5, 11.5])
    from nnilc_opt.rig.identify.frf import plot_frf

    p = plot_frf(fr, tmp_path / "frf.png", model=res.rig.plant())
    assert p.stat().st_size > 10_000
    assert "excited lines" in res.summary()


def test_steady_period_skips_the_fade_in():
    ts = 1e-3
    r = Reference(kind="multisine", components=((1, 2.0), (3, 1.0)), duration_s=5).samples(ts)
    start, P = steady_period(r)
    assert P == 1000 and start == 1000   # the 0.25 s fade-in spoils the first period only
    assert steady_period(r, period=1000) == (1000, 1000)
    assert steady_period(Reference(kind="smooth-sine", frequency_hz=0.3, amplitude_mm=1, duration_s=5).samples(ts)) \
        is None                          # fewer than three periods
    with pytest.raises(ParameterError, match="period"):
        steady_period(r, period=2)


# ----------------------------------------------------------------------------------------------
# the [rig] table
# ----------------------------------------------------------------------------------------------
def test_rig_toml_round_trip_pid(trials_a):
    res = identify_loop(trials_a, rig_a(), friction="static", iv_iterations=1, frf=False)
    t = tomllib.loads(res.rig_toml())["rig"]
    assert t["ts"] == 5e-4 and t["friction"] == "static" and t["v_min"] == -10.0 and t["v_max"] == 10.0
    c = t["controller"]
    assert c["type"] == "pid" and c["anti_windup"] == "conditional" and c["error_unit"] == "mm"
    for k, v in (("kp", 0.6), ("ki", 10.0), ("kd", 0.005), ("tf", 0.5e-3)):
        assert c[k] == pytest.approx(v, rel=1e-9), k
    p = t["plant"]
    assert p["type"] == "rigid-body" and p["gain"] == 2.0
    for k in ("M", "C", "Ks"):
        assert p[k] == pytest.approx(res.rig.actuator.__dict__[k], rel=1e-11)
    assert t["friction_params"]["Fc"] == pytest.approx(res.params["Fc"], rel=1e-11)
    assert t["friction_params"]["offset"] == pytest.approx(res.params["offset"], rel=1e-11, abs=1e-15)
    s = t["series"]
    assert s["domain"] == "z" and s["num"] == pytest.approx(rig_a().series[0]) and s["den"] == pytest.approx(
        rig_a().series[1])


def test_rig_toml_ss_controller_and_pi():
    rig = rig_b()
    # PI then lead has a PID's transfer function, but its integrator feeds the lead: the anti-windup
    # would hold another state, so it is written as state space
    assert pid_gains(rig.controller) is None
    text = identify_loop(_simulate(rig, REFS_B[1:], 5), rig, friction="static", iv_iterations=0,
                         frf=False).rig_toml()
    c = tomllib.loads(text)["rig"]["controller"]
    assert c["type"] == "ss" and c["integrator"] == 0
    A, B, C, D = (np.array(c[k], float) for k in ("A", "B", "C", "D"))
    ctrl = Controller(A, B, -B, C, float(D), -float(D), rig.ts, integrator=0)
    f = np.array([0.5, 5.0, 50.0])

    def on_error(k):
        s = k.ss()
        return DiscreteSS(s.A, s.B[:, :1], s.C, s.D[:, :1], rig.ts).freqresp(f)

    assert on_error(ctrl) == pytest.approx(on_error(rig.controller), rel=1e-10)
    paper = pid_gains(Controller.pi(0.12, 0.5e-3, 1e-3))
    assert paper == pytest.approx({"kp": 0.12, "ki": 0.5, "kd": 0.0, "tf": 0.0}, rel=1e-9, abs=1e-12)
    assert pid_gains(Controller.emps()) is None           # two degrees of freedom


# ----------------------------------------------------------------------------------------------
# errors
# ----------------------------------------------------------------------------------------------
def test_no_excitation_errors():
    rig = rig_a()
    ts = rig.ts
    t = np.arange(int(2.0 / ts)) * ts
    ramp = 20.0 * (t - np.sin(2 * np.pi * t / 2.0) * 2.0 / (2 * np.pi))   # mm, the velocity never changes sign
    tr = simulate_trial(rig, ramp, seed=1)
    with pytest.raises(SignalError, match="never changes sign"):
        identify_loop([tr], rig, friction="coulomb")
    y = 3.0 * np.sin(2 * np.pi * 5.0 * t)       # one frequency: M w^2 and Ks cannot be told apart
    with pytest.raises(SignalError, match=r"rank deficient \(condition number [0-9.e+]+ > 1000\).*'(M|Ks)'"):
        identify_loop([(y, y, 0.1 * np.cos(2 * np.pi * 5.0 * t))], rig, friction="none", iv_iterations=0)


def test_ts_mismatch_and_bad_input(trials_a):
    rig = rig_a()
    log = trials_to_log(trials_a[1:2], rig)
    with pytest.raises(SamplingTimeError, match=r"ts: .* ts = 0\.0005 s, the rig .* ts = 0\.001 s"):
        identify_loop(log, rig.with_(ts=1e-3, controller=_pid(0.6, 10.0, 0.005, 0.5e-3, 1e-3), series=None))
    y = trials_a[1].y.copy()
    y[17] = np.nan
    with pytest.raises(SignalError, match=r"\.y: contains NaN or inf at sample 17"):
        identify_loop([(trials_a[1].r, y, trials_a[1].v_applied)], rig)
    with pytest.raises(SignalError, match="too short"):
        identify_loop([(trials_a[1].r[:300], trials_a[1].y[:300])], rig)
    with pytest.raises(SignalError, match="expected 6000 samples like r"):
        identify_loop([(trials_a[1].r, trials_a[1].y[:-1])], rig)
    with pytest.raises(ParameterError, match="friction: expected one of"):
        identify_loop(trials_a, rig, friction="lugre")
    with pytest.raises(ParameterError, match="fit: expected distinct names"):
        identify_loop(trials_a, rig, fit=("M", "Fv"))
    assert issubclass(SamplingTimeError, NnilcError)


def test_log_path_agrees_with_arrays(trials_a):
    rig = rig_a()
    log = trials_to_log(trials_a, rig, [r.label for r in REFS_A])
    a = identify_loop(log, rig, iv_iterations=0, frf=False)
    b = identify_loop(trials_a, rig, iv_iterations=0, frf=False)
    assert a.params == pytest.approx(b.params, rel=1e-12)
    assert effective_command(np.r_[1.0, np.zeros(9)], rig)[:2].tolist() == pytest.approx([0.0, rig.series[0][0]])


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------
def test_cli_identify_config_json_out_plot(tmp_path, capsys):
    from nnilc_opt.cli import main
    from nnilc_opt.io import write_campaign

    rig = rig_preset("voice-coil", "static").with_(sensor=Sensor(noise_std_mm=0.005, bits=0),
                                                   friction=StaticFriction(Fc=10.0, Fs=10.0, vs=1e-3, Fv=0.0))
    refs = (Reference(kind="multisine", components=((1, 10.0), (3, 5.0), (7, 2.0)), duration_s=5),
            Reference(kind="smooth-sine", frequency_hz=1.5, amplitude_mm=15, duration_s=3))
    log = tmp_path / "log.h5"
    trials = [simulate_trial(rig, r.samples(rig.ts), seed=11 + i) for i, r in enumerate(refs)]  # 5 % needs no fine steps
    write_campaign(log, trials_to_log(trials, rig, [r.label for r in refs]))
    base = tmp_path / "base.toml"
    base.write_text('[rig]\npreset = "voice-coil"\nfriction = "none"\n')
    out = tmp_path / "rig.toml"
    assert main(["identify", str(log), "--config", str(base), "--json", "--out", str(out),
                 "--plot", str(tmp_path / "figs")]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["method"] == "IDIM-IV" and doc["friction"] == "static"
    for k, v in (("M", 1.0), ("C", 60.0), ("Ks", 200.0), ("Fc", 10.0)):
        assert doc["params"][k] == pytest.approx(v, rel=0.05), k
    t = tomllib.loads(out.read_text())["rig"]
    assert t["plant"]["M"] == pytest.approx(doc["params"]["M"], rel=1e-11)
    assert t["controller"]["type"] == "pi" and t["controller"]["ki"] == pytest.approx(0.5, rel=1e-9)
    assert (tmp_path / "figs" / "identify_frf.png").stat().st_size > 10_000
    # text output; --out never overwrites an input
    assert main(["identify", str(log), "--config", str(base), "--out", str(log)]) == 2
    assert "is an input of the command" in capsys.readouterr().err
    assert main(["identify", str(log), "--config", str(base), "--friction", "asymmetric"]) == 2
    assert "--friction" in capsys.readouterr().err
    assert main(["identify", str(log), str(log)]) == 2      # the EMPS path takes one log
    assert "one LOG" in capsys.readouterr().err
