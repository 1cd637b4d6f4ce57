"""The lab's own loop from the configuration (issue 28, items 1 and 2).

``[rig] ts``, ``[rig.controller]`` (pi/pid/tf/ss/preset), ``[rig.plant]`` (rigid-body/tf/ss), ``[rig.series]
domain = "s"``, and robustness (``[stability.uncertainty] poles``) for every model the configuration describes.
Truth comes from hand recursions, ``scipy.signal.cont2discrete`` and :meth:`DiscreteSS.simulate` of the closed loop.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import cont2discrete

from nnilc_opt.config import load_config, parse_config
from nnilc_opt.errors import ConfigError, NnilcError, ParameterError, SamplingTimeError, StabilityConfigError
from nnilc_opt.friction import NoFriction, friction_preset
from nnilc_opt.plant import (Actuator, Controller, LinearPlant, Rig, Sensor, continuous_tf_to_z, preset_controller,
                             rig_preset)
from nnilc_opt.sim import SimOptions, python_reference_trial, simulate_trial
from nnilc_opt.sim.structure import structure
from nnilc_opt.stability import UncertaintySet, check

LAW = {"type": "plant-inversion", "beta": 0.5}
QUIET = {"noise_std_mm": 0.0, "bits": 0}


def _cfg(rig: dict, **top):
    return parse_config({"law": dict(LAW), "rig": rig, **top})


# ----------------------------------------------------------------------------------------------
# the two lab rigs of the issue
# ----------------------------------------------------------------------------------------------
DC_MOTOR_TOML = """
name = "dc-motor-pid-2khz"
[rig]
ts = 5e-4
friction = "static"
friction_params = {Fc = 1.0, Fs = 1.2, vs = 0.01, Fv = 0.0}
v_min = -10.0
v_max = 10.0
[rig.plant]
type = "rigid-body"
M = 0.5
C = 5.0
Ks = 0.0
gain = 20.0
[rig.series]            # the electrical pole of the motor, 2 ms
domain = "s"
num = [1.0]
den = [0.002, 1.0]
[rig.controller]
type = "pid"
kp = 0.2
ki = 2.0
kd = 0.004
tf = 0.0005
[law]
type = "plant-inversion"
beta = 0.5
[task]
reference = "smooth-sine:1:5"
duration_s = 1.0
trials = 2
[stability.uncertainty]
M = 0.1
C = 0.1
Ks = 0.0
gain = 0.1
poles = 0.1
"""

TWO_MASS_TOML = """
name = "two-mass-pi-lead-500hz"
[rig]
ts = 2e-3
friction = "default"
v_min = -5.0
v_max = 5.0
[rig.plant]
M = 2.0
C = 20.0
Ks = 0.0
gain = 40.0
[rig.series]            # the resonance 40 Hz, 5 % damping: wr^2 / (s^2 + 2 z wr s + wr^2)
domain = "s"
num = [63165.468]
den = [1.0, 25.132741, 63165.468]
[rig.controller]        # PI (kp 0.08 V/mm, ki 0.4 V/(mm s)) times a lead 4 Hz -> 25 Hz (bilinear at 2 ms)
type = "tf"
num = [0.44741262, -0.86845737, 0.42126196]
den = [1.0, -1.7284895, 0.7284895]
[law]
type = "plant-inversion"
beta = 0.5
[task]
reference = "smooth-sine:0.5:5"
duration_s = 2.0
trials = 2
[stability.uncertainty]
M = 0.1
C = 0.1
Ks = 0.0
gain = 0.1
poles = 0.05
"""


@pytest.fixture(scope="module")
def lab_configs(tmp_path_factory):
    d = tmp_path_factory.mktemp("lab")
    out = {}
    for name, text in (("dc", DC_MOTOR_TOML), ("two_mass", TWO_MASS_TOML)):
        p = d / f"{name}.toml"
        p.write_text(text)
        out[name] = load_config(p)
    return out


def test_lab_configs_load(lab_configs):
    dc, tm = lab_configs["dc"].model, lab_configs["two_mass"].model
    assert dc.ts == 5e-4 and dc.controller.name == "pid" and dc.controller.ts == 5e-4
    assert dc.series_continuous == ((1.0,), (0.002, 1.0)) and dc.actuator.M == 0.5 and dc.friction.kind == "static"
    assert tm.ts == 2e-3 and tm.controller.name == "tf" and tm.controller.integrator == 0
    assert tm.friction.kind == "lugre" and tm.series_continuous is not None
    for rig in (dc, tm):
        assert np.max(np.abs(rig.closed_loop().poles())) < 1.0


@pytest.mark.parametrize("name", ["dc", "two_mass"])
def test_lab_configs_check_robust(lab_configs, name):
    from nnilc_opt.cli.check import _check_text, check_config

    cfg = lab_configs[name]
    rep = check_config(cfg, N=400)
    rb = rep.robust
    assert rb is not None and rb.n_members == 3 ** 4 and "dpoles" in rb.worst_parameters
    assert rb.verdict.split()[0] in ("monotonic", "asymptotic", "undetermined", "divergent")
    text = _check_text(rep)
    assert "poles ×" in text and "M = " in text
    assert rep.noise is not None or cfg.model.sensor.noise_std_mm == 0.0


# ----------------------------------------------------------------------------------------------
# the controller
# ----------------------------------------------------------------------------------------------
def _pid_by_hand(e, kp, ki, kd, tf, ts):
    """PID of the contract by its recursions: forward-Euler integrator, backward-Euler filtered derivative."""
    I, d_prev, e_prev, v = 0.0, 0.0, 0.0, []
    for ek in e:
        d = (tf * d_prev + kd * (ek - e_prev)) / (tf + ts)  # (tf + ts) d[k] - tf d[k-1] = kd (e[k] - e[k-1])
        v.append(kp * ek + I + d)
        I += ki * ts * ek
        d_prev, e_prev = d, ek
    return np.array(v)


def _requested(ctrl, e):
    """The controller's command for the error ``e`` (reference ``e``, reading 0), no limits reached."""
    return ctrl.requested_command(np.asarray(e), np.zeros(len(e)), -1e9, 1e9)


def test_pid_discretization_by_hand():
    rng = np.random.default_rng(3)
    e = rng.standard_normal(300)
    for kp, ki, kd, tf, ts in ((0.2, 2.0, 0.004, 5e-4, 5e-4), (0.12, 0.5, 0.0, 0.0, 1e-3), (1.0, 0.0, 0.01, 0.0, 1e-3),
                               (0.3, 0.0, 0.0, 0.0, 2e-3)):
        c = Controller.pid(kp, ki, kd, tf, ts)
        np.testing.assert_allclose(_requested(c, e), _pid_by_hand(e, kp, ki, kd, tf, ts), rtol=1e-12, atol=1e-12)
        assert (c.integrator == 0) == (ki > 0)
        assert c.Dr == -c.Dy and np.allclose(c.Br, -np.asarray(c.By))
    # reading y enters with the opposite sign: e = r - y
    c = Controller.pid(0.2, 2.0, 0.004, 5e-4, 5e-4)
    y = rng.standard_normal(50)
    np.testing.assert_allclose(c.requested_command(np.zeros(50), y, -1e9, 1e9), _requested(c, -y), rtol=1e-12,
                               atol=1e-12)


def test_pid_equals_paper_pi_and_error_units():
    a, b = Controller.pi(0.12, 0.5e-3, 1e-3), Controller.pid(0.12, 0.5, ts=1e-3)
    assert (a.Ac, a.Br, a.By, a.Cc, a.Dr, a.Dy, a.integrator) == (b.Ac, b.Br, b.By, b.Cc, b.Dr, b.Dy, b.integrator)
    e = np.linspace(-1, 1, 40)
    mm = Controller.pid(0.2, 2.0, 0.004, 5e-4, 5e-4)
    m = Controller.pid(200.0, 2000.0, 4.0, 5e-4, 5e-4, error_scale=1e-3)  # gains per m
    np.testing.assert_allclose(_requested(m, e), _requested(mm, e), rtol=1e-12)
    cfg = _cfg({"ts": 5e-4, "controller": {"type": "pid", "kp": 200.0, "ki": 2000.0, "kd": 4.0, "tf": 5e-4,
                                            "error_unit": "m"}})
    np.testing.assert_allclose(_requested(cfg.model.controller, e), _requested(mm, e), rtol=1e-12)


def test_tf_and_ss_controllers_equal_the_pid():
    kp, ki, kd, tf, ts = 0.2, 2.0, 0.004, 5e-4, 5e-4
    pid = Controller.pid(kp, ki, kd, tf, ts)
    # C(z) = kp + ki ts/(z - 1) + kd (z - 1)/((tf + ts) z - tf)
    dd = np.array([tf + ts, -tf])
    num = np.polyadd(np.polyadd(kp * np.polymul([1, -1], dd), ki * ts * dd), kd * np.polymul([1, -1], [1, -1]))
    den = np.polymul([1, -1], dd)
    ctf = Controller.from_tf(num, den, ts)
    assert ctf.integrator == 0 and ctf.Ac[0] == (1.0, 0.0)  # the integrator is its own state
    css = Controller.from_ss(np.diag(np.diag(np.asarray(pid.Ac))), pid.Br, pid.Cc, pid.Dr, ts, integrator=0)
    e = np.random.default_rng(1).standard_normal(400)
    ref = _requested(pid, e)
    for c in (ctf, css):
        np.testing.assert_allclose(_requested(c, e), ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref)))
    # anti-windup: the same held integrator under saturation
    vt = np.array([ctf.requested_command(8 * np.ones(200), np.zeros(200), -1.0, 1.0)[-1],
                   pid.requested_command(8 * np.ones(200), np.zeros(200), -1.0, 1.0)[-1]])
    assert abs(vt[0] - vt[1]) < 1e-9
    # the configuration's tf and ss controllers
    cfg = _cfg({"ts": ts, "controller": {"type": "tf", "num": [float(x) for x in num], "den": [float(x) for x in den]}})
    np.testing.assert_allclose(_requested(cfg.model.controller, e), ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(ref)))
    A = [[float(x) for x in row] for row in np.diag(np.diag(np.asarray(pid.Ac)))]
    cfg = _cfg({"ts": ts, "controller": {"type": "ss", "A": A, "B": list(pid.Br), "C": list(pid.Cc), "D": pid.Dr,
                                         "integrator": 0}})
    np.testing.assert_allclose(_requested(cfg.model.controller, e), ref, rtol=1e-12, atol=1e-12)


def test_ts_without_controller_rebuilds_the_preset():
    cfg = _cfg({"ts": 5e-4})
    c = cfg.model.controller
    assert c.ts == 5e-4 and c.Br == (0.5 * 5e-4,) and c.Dr == 0.12  # ki = 0.5 V/(mm s) kept, Ki = ki ts
    assert _cfg({"ts": 1e-3}).model.controller == Controller.pi()
    emps = _cfg({"preset": "emps", "ts": 5e-4}).model
    assert emps.controller == Controller.emps(ts=5e-4) == preset_controller("emps", 5e-4)
    assert _cfg({"ts": 5e-4, "controller": {"type": "preset"}}).model.controller == c


# ----------------------------------------------------------------------------------------------
# validation: each new key refused with its name and the expected value
# ----------------------------------------------------------------------------------------------
BAD = [
    ({"ts": 0.0}, r"rig\.ts: expected a finite number in \(0, 1\]"),
    ({"ts": -1e-3}, r"rig\.ts: expected"),
    ({"ts": 2.0}, r"rig\.ts: expected"),
    ({"ts": math.inf}, r"rig\.ts: expected a finite number"),
    ({"ts": "1ms"}, r"rig\.ts: expected"),
    ({"controller": {"type": "lqr"}}, r"rig\.controller\.type: expected one of"),
    ({"controller": {"type": "pi"}}, r"rig\.controller\.kp: required for type 'pi'"),
    ({"controller": {"type": "pi", "kp": -0.1}}, r"rig\.controller\.kp: expected a finite number >= 0"),
    ({"controller": {"type": "pi", "kp": 0.1, "kd": 0.01}}, r"rig\.controller: key\(s\) \['kd'\] do not apply to type 'pi'"),
    ({"controller": {"type": "pid", "kp": 0.1, "kd": 0.01, "tf": -1e-3}}, r"rig\.controller\.tf: expected a finite number >= 0"),
    ({"controller": {"type": "pid", "kp": 0.1, "ki": math.nan}}, r"rig\.controller\.ki: expected a finite number"),
    ({"controller": {"type": "pid", "kp": 0.0}}, r"rig\.controller: .*at least one gain > 0"),
    ({"controller": {"type": "pi", "kp": 0.1, "anti_windup": "clamp"}}, r"rig\.controller\.anti_windup: expected one of"),
    ({"controller": {"type": "pi", "kp": 0.1, "error_unit": "inch"}}, r"rig\.controller\.error_unit: expected one of"),
    ({"controller": {"type": "tf", "num": [1.0, 0.0, 0.0], "den": [1.0, -1.0]}},
     r"rig\.controller\.num: improper transfer function"),
    ({"controller": {"type": "tf", "num": [0.1]}}, r"rig\.controller\.den: required for type 'tf'"),
    ({"controller": {"type": "tf", "num": [0.1], "den": [0.0, 0.0]}}, r"rig\.controller: .*non-zero polynomial"),
    ({"controller": {"type": "tf", "num": [0.1, math.inf], "den": [1.0, -1.0]}}, r"rig\.controller\.num\[1\]"),
    ({"controller": {"type": "ss", "A": [[1.0, 0.0]], "B": [1.0], "C": [1.0]}}, r"rig\.controller\.A\[0\]: expected"),
    ({"controller": {"type": "ss", "A": [[1.0]], "B": [1.0, 2.0], "C": [1.0]}}, r"rig\.controller\.B: expected 1 numbers"),
    ({"controller": {"type": "ss", "A": [[1.0]], "B": [1e-3], "C": [1.0], "integrator": 1}},
     r"rig\.controller\.integrator: expected a state index in \[0, 0\]"),
    ({"controller": {"type": "pi", "kp": 50.0, "ki": 0.5}},
     r"rig: the loop is unstable under feedback alone: closed-loop pole.*\[rig\.controller\]"),
    ({"plant": {"type": "lti"}}, r"rig\.plant\.type: expected one of"),
    ({"plant": {"type": "tf", "num": [1.0, 2.0, 3.0], "den": [1.0, 1.0]}}, r"rig\.plant\.num: .*improper \(a pole at infinity\)"),
    ({"plant": {"type": "tf", "num": [1.0, 2.0], "den": [1.0, 1.0]}}, r"rig\.plant\.num: .*biproper"),
    ({"plant": {"type": "tf", "num": [1.0], "den": [0.0, 0.0, 1.0]}}, r"rig\.plant: .*"),
    ({"plant": {"type": "tf", "num": [80000.0], "den": [1.0, 60.0, 200.0]}, "friction": "static"},
     r"rig\.friction: a tf \[rig\.plant\] takes no friction; expected \"none\".*rigid-body.*\[rig\.series\]"),
    ({"plant": {"type": "tf", "num": [80000.0], "den": [1.0, 60.0, 200.0]}, "friction_params": {"Fc": 1.0}},
     r"rig\.friction_params: a tf \[rig\.plant\] takes no friction"),
    ({"plant": {"type": "ss", "A": [[0.0, 1.0], [-200.0, -60.0]], "B": [0.0, 80.0], "C": [1000.0, 0.0], "D": 0.5}},
     r"rig\.plant\.D: expected 0"),
    ({"plant": {"type": "ss", "A": [[0.0, 1.0], [-200.0]], "B": [0.0, 80.0], "C": [1000.0, 0.0]}}, r"rig\.plant\.A\[1\]"),
    ({"plant": {"type": "ss", "A": [[0.0, 1.0], [-200.0, -60.0]], "B": [0.0, 80.0], "C": [1000.0]}},
     r"rig\.plant\.C: expected 2 numbers"),
    ({"plant": {"type": "tf", "num": [1.0], "den": [1.0, 1.0], "domain": "w"}}, r"rig\.plant\.domain: expected one of"),
    ({"plant": {"type": "tf", "num": [1.0], "den": [1.0, 1.0], "M": 2.0}}, r"rig\.plant: key\(s\) \['M'\] do not apply"),
    ({"plant": {"M": -1.0}}, r"rig\.plant\.M: expected a finite number > 0"),
    ({"plant": {"C": -1.0}}, r"rig\.plant\.C: expected a finite number >= 0"),
    ({"plant": {"M": 2.0}, "actuator": {"M": 2.0}}, r"rig\.actuator: .*alias.*give one of the two"),
    ({"series": {"num": [1.0], "den": [1.0, 1.0], "domain": "w"}}, r"rig\.series\.domain: expected one of"),
    ({"series": {"num": [1.0, 0.0, 0.0], "den": [1.0, 1.0], "domain": "s"}}, r"rig\.series\.num: improper"),
    ({"series": {"num": [1.0], "den": [1.0, -5.0], "domain": "s"}}, r"rig.series: expected a stable continuous filter"),
]


@pytest.mark.parametrize("rig,match", BAD, ids=[m[:40] for _, m in BAD])
def test_new_keys_refused_naming_the_key(rig, match):
    with pytest.raises(ConfigError, match=match):
        _cfg(rig)


def test_uncertainty_poles_validation():
    with pytest.raises(ConfigError, match=r"stability\.uncertainty\.poles: expected a finite number in \[0, 1\)"):
        _cfg({}, stability={"uncertainty": {"poles": 1.5}})
    with pytest.raises(StabilityConfigError, match=r"uncertainty\.poles: the rig has no tf/ss \[rig\.plant\]"):
        UncertaintySet(poles=0.1).members(rig_preset("voice-coil", friction="none"))
    with pytest.raises(StabilityConfigError, match=r"uncertainty\.poles"):
        UncertaintySet(poles=-0.1)


def test_linear_plant_refusals_elsewhere():
    lp = LinearPlant.from_tf([80000.0], [1.0, 60.0, 200.0])
    with pytest.raises(ParameterError, match=r"rig\.friction: a tf/ss plant takes no friction"):
        Rig(linear=lp)
    rig = Rig(linear=lp, friction=NoFriction())
    with pytest.raises(ParameterError, match="friction diagnostic needs a rigid-body plant"):
        rig.diagnostic()
    from nnilc_opt.loop import FilterSettings, _filter_model

    with pytest.raises(ParameterError, match="Kalman filter model 'actuator'"):
        _filter_model(FilterSettings(mode="kalman", model="actuator"), rig)
    _filter_model(FilterSettings(mode="kalman", model="kinematic"), rig)  # works with any plant
    from nnilc_opt.sim import RigidBodyFriction

    with pytest.raises(ParameterError, match="stick-slip simulator"):
        RigidBodyFriction.from_rig(rig)
    zlp = LinearPlant.from_tf([0.01], [1.0, -0.9], domain="z", ts=1e-3)
    with pytest.raises(SamplingTimeError, match="plant.ts"):
        Rig(linear=zlp, friction=NoFriction(), ts=5e-4, controller=Controller.pi(ts=5e-4))


# ----------------------------------------------------------------------------------------------
# ZOH of the continuous series filter and of the plant
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("num,den", [([1.0], [0.002, 1.0]),
                                     ([63165.468], [1.0, 25.132741, 63165.468]),
                                     ([0.004, 1.0], [0.002, 1.0])])  # a lead: biproper, D != 0 allowed in series
def test_series_zoh_against_scipy(num, den):
    for ts in (5e-4, 2e-3):
        nz, dz = continuous_tf_to_z(num, den, ts)
        n_ref, d_ref, _ = cont2discrete((num, den), ts, method="zoh")
        n_ref = np.ravel(n_ref)
        scale = np.max(np.abs(n_ref))
        np.testing.assert_allclose(np.r_[np.zeros(len(n_ref) - len(nz)), nz], n_ref, rtol=1e-9, atol=1e-12 * scale)
        np.testing.assert_allclose(dz, np.ravel(d_ref), rtol=1e-9, atol=1e-12)
        cfg = _cfg({"ts": ts, "series": {"domain": "s", "num": num, "den": den}})
        assert cfg.model.series == (nz, dz)


def test_tf_plant_equals_the_rigid_body():
    """``80000/(s² + 60 s + 200)`` mm/V is the default actuator: the same frequency response and closed loop."""
    rb = _cfg({"friction": "none"}).model
    lin = _cfg({"plant": {"type": "tf", "num": [80000.0], "den": [1.0, 60.0, 200.0]}}).model
    assert lin.linear is not None and lin.friction.kind == "none"
    f = np.geomspace(0.1, 499.0, 50)
    np.testing.assert_allclose(lin.plant().freqresp(f), rb.plant().freqresp(f), rtol=1e-9)
    np.testing.assert_allclose(np.sort_complex(lin.closed_loop().poles()), np.sort_complex(rb.closed_loop().poles()),
                               rtol=1e-9)
    ss = _cfg({"plant": {"type": "ss", "A": [[0.0, 1.0], [-200.0, -60.0]], "B": [0.0, 80.0], "C": [1000.0, 0.0]}}).model
    np.testing.assert_allclose(ss.plant().freqresp(f), rb.plant().freqresp(f), rtol=1e-9)
    # a discrete plant at ts: the ZOH of the same system given in z
    p = rb.plant()
    z = _cfg({"plant": {"type": "ss", "domain": "z", "A": p.A.tolist(), "B": p.B[:, 0].tolist(),
                        "C": p.C[0].tolist()}}).model
    np.testing.assert_allclose(z.plant().freqresp(f), rb.plant().freqresp(f), rtol=1e-12)


# ----------------------------------------------------------------------------------------------
# the simulator runs a linear plant
# ----------------------------------------------------------------------------------------------
def _linear_rigs():
    lp = LinearPlant.from_tf([4.0e4], [0.002, 1.02, 10.0, 0.0])  # a DC motor with its electrical pole, integrating
    rig1 = Rig(linear=lp, friction=NoFriction(), sensor=Sensor(**QUIET), ts=5e-4, v_min=-10.0, v_max=10.0,
               controller=Controller.pid(0.2, 2.0, 0.004, 5e-4, 5e-4), name="dc-tf")
    zp = LinearPlant.from_tf([0.004, 0.0037], [1.0, -1.9, 0.9048], domain="z", ts=1e-3)
    rig2 = Rig(linear=zp, friction=NoFriction(), sensor=Sensor(**QUIET), delay_samples=1,
               series_continuous=((1.0,), (0.001, 1.0)), name="z-plant")
    return rig1, rig2


@pytest.mark.parametrize("which", [0, 1])
def test_linear_plant_simulated_equals_closed_loop(which):
    rig = _linear_rigs()[which]
    assert np.max(np.abs(rig.closed_loop().poles())) < 1.0
    N = 1200
    t = np.arange(N) * rig.ts
    r = 2.0 * np.sin(2 * np.pi * 2.0 * t) * (1 - np.exp(-t / 0.05))
    u = 0.05 * np.sin(2 * np.pi * 7.0 * t)
    y_lin = rig.closed_loop().simulate(np.c_[r, u])
    ref = np.max(np.abs(y_lin[:, 0]))
    outs = [simulate_trial(rig, r, u, seed=None), simulate_trial(rig, r, u, seed=None,
                                                                options=SimOptions(compiled=False))]
    for tr in outs:
        assert not tr.saturated.any()
        np.testing.assert_allclose(tr.y_true, y_lin[:, 0], rtol=0, atol=1e-9 * ref)
        np.testing.assert_allclose(tr.v, y_lin[:, 1], rtol=0, atol=1e-9 * np.max(np.abs(y_lin[:, 1])))
    np.testing.assert_allclose(python_reference_trial(rig, r, u), y_lin[:, 0], rtol=0, atol=1e-9 * ref)
    assert structure(rig, 8, True).n_plant == rig.linear.nx


def test_linear_plant_one_compile_per_structure():
    from nnilc_opt.sim.kernel import kernel

    rig = _linear_rigs()[0]
    other = rig.with_(linear=rig.linear.scaled(1.1, 0.9))
    assert structure(rig, 8, True) == structure(other, 8, True)
    assert kernel(structure(rig, 8, True)) is kernel(structure(other, 8, True))


# ----------------------------------------------------------------------------------------------
# the rigid-body default is unchanged
# ----------------------------------------------------------------------------------------------
def test_default_rig_bit_for_bit():
    """The default configuration's rig is the old explicit construction, and simulates to the same bits."""
    old = Rig(actuator=Actuator(), friction=friction_preset("default"), controller=Controller.pi(), sensor=Sensor(),
              v_min=-1.5, v_max=1.5, ts=1e-3, architecture="serial", name="voice-coil")
    for rig in (_cfg({}).model, _cfg({"ts": 1e-3, "plant": {"type": "rigid-body"}, "controller": {"type": "preset"}}).model):
        assert rig == old and rig.linear is None and rig.series_continuous is None
        assert structure(rig, 8, True) == structure(old, 8, True)
        r = 10.0 * np.sin(2 * np.pi * np.arange(1500) * 1e-3)
        a, b = simulate_trial(rig, r, seed=3), simulate_trial(old, r, seed=3)
        assert np.array_equal(a.y, b.y) and np.array_equal(a.v, b.v)
    # the members of a rigid-body uncertainty set are the old ones (no poles axis)
    mem = UncertaintySet().members(old)
    assert len(mem) == 81 and list(mem[1].params) == ["M", "C", "Ks", "gain", "delay", "dM", "dC", "dKs", "dgain"]


# ----------------------------------------------------------------------------------------------
# robustness for any model
# ----------------------------------------------------------------------------------------------
def test_frequency_scaling_of_members():
    lp = LinearPlant.from_tf([80000.0], [1.0, 60.0, 200.0])
    sc = lp.scaled(1.2, 1.1)
    A0, A1 = lp.continuous()[0], sc.continuous()[0]
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(A1).real), 1.1 * np.sort(np.linalg.eigvals(A0).real),
                               rtol=1e-12)
    dc0 = -(lp.continuous()[2] @ np.linalg.solve(A0, lp.continuous()[1]))
    dc1 = -(sc.continuous()[2] @ np.linalg.solve(A1, sc.continuous()[1]))
    np.testing.assert_allclose(dc1, 1.2 * dc0, rtol=1e-12)
    # a discrete plant scales through its continuous equivalent: the ZOH of the scaled continuous plant
    zp = LinearPlant(*[m for m in (lambda d: (d.A, d.B[:, 0], d.C[0]))(lp.discrete(1e-3))], domain="z", ts=1e-3)
    f = np.geomspace(0.1, 499.0, 40)
    np.testing.assert_allclose(zp.scaled(1.2, 1.1).discrete(1e-3).freqresp(f), sc.discrete(1e-3).freqresp(f),
                               rtol=1e-7)
    # a continuous series filter: poles and zeros times (1 + d)
    rig = _cfg({"series": {"domain": "s", "num": [1.0], "den": [0.002, 1.0]}, "friction": "none"}).model
    mem = UncertaintySet(M=0.0, C=0.0, Ks=0.0, gain=0.0, poles=0.2).members(rig)
    assert [m.params["dpoles"] for m in mem] == [-0.2, 0.0, 0.2]
    assert mem[2].rig.series_continuous == ((1.0,), (0.002 / 1.2, 1.0))


def test_check_robust_on_a_tf_plant():
    from nnilc_opt.cli.check import _check_text, check_config

    cfg = _cfg({"plant": {"type": "tf", "num": [80000.0], "den": [1.0, 60.0, 200.0]}, "sensor": {"noise_std_mm": 0.002}},
               task={"reference": "smooth-sine:1:5", "duration_s": 0.5, "trials": 2},
               stability={"uncertainty": {"gain": 0.1, "poles": 0.1, "max_delay": 1}})
    rep = check_config(cfg)
    rb = rep.robust
    assert rb.n_members == 3 * 3 * 2 and set(rb.worst_parameters) == {"gain", "poles", "delay", "dgain", "dpoles"}
    assert rep.noise is not None and rep.noise.verdict
    text = _check_text(rep)
    assert "worst member: gain ×" in text and "poles ×" in text and "M =" not in text
    # direct call with an UncertaintySet
    rep2 = check(cfg.model, cfg.variants[0].law, 300, uncertainty=UncertaintySet(gain=0.2, poles=0.2), noise=None)
    assert rep2.robust.n_members == 9


def test_errors_are_project_errors():
    with pytest.raises(NnilcError):
        LinearPlant.from_tf([1.0, 1.0], [1.0, 1.0])
    with pytest.raises(ParameterError, match="controller.kd"):
        Controller.pid(0.1, kd=-1.0)
    with pytest.raises(ParameterError, match="controller: improper"):
        Controller.from_tf([1.0, 0.0, 0.0], [1.0, -1.0], 1e-3)


def test_docs_examples_are_the_tested_rigs(lab_configs):
    """The two examples of docs/rig-model.md, "Your own loop", build the rigs the tests above check."""
    import re
    import tomllib
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "rig-model.md").read_text()
    section = page.split("## Your own loop", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```toml\n(.*?)```", section, re.S)
    assert len(blocks) == 2
    for text, name in zip(blocks, ("dc", "two_mass")):
        cfg = parse_config({**tomllib.loads(text), "law": dict(LAW)})
        assert cfg.model == lab_configs[name].model


def test_config_refuses_what_a_tf_plant_cannot_do():
    rig = {"plant": {"type": "tf", "num": [80000.0], "den": [1.0, 60.0, 200.0]}}
    with pytest.raises(ConfigError, match=r"filter\.model: the Kalman model 'actuator' is built on a rigid-body plant"):
        _cfg(rig, filter={"mode": "kalman", "model": "actuator"})
    assert _cfg(rig, filter={"mode": "rts", "model": "kinematic"}).model.linear is not None
    with pytest.raises(ConfigError, match=r"plant\.ts: expected the rig's ts"):
        _cfg({}, plant={"ts": 5e-4})
