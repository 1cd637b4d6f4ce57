"""The actual plant in configs: an unmodelled command delay and a series transfer function, in the
simulator (every route) and in the lifted loop that the laws and the checker use."""

import numpy as np
import pytest
import scipy.signal as sig

from nnilc_opt.config import parse_config
from nnilc_opt.errors import ConfigError, NnilcError, ParameterError
from nnilc_opt.lifted import LiftedLoop
from nnilc_opt.plant import rig_preset
from nnilc_opt.signals import Reference
from nnilc_opt.sim import SimOptions, python_reference_trial, simulate_trial

TS = 1e-3


def _resonance(f_hz=80.0, zeta=0.02):
    w = 2 * np.pi * f_hz
    b, a = sig.cont2discrete(([w * w], [1, 2 * zeta * w, w * w]), TS, method="zoh")[:2]
    return tuple(np.ravel(b)), tuple(a)


def _allpass(f_hz=100.0):
    w = 2 * np.pi * f_hz
    b, a = sig.cont2discrete(([-1, w], [1, w]), TS, method="bilinear")[:2]
    return tuple(np.ravel(b)), tuple(a)


CASES = {"delay2": dict(delay_samples=2), "delay5": dict(delay_samples=5), "res80": dict(series=_resonance(80)),
         "allpass100": dict(series=_allpass(100)), "delay3+res150": dict(delay_samples=3, series=_resonance(150))}


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("friction", ["none", "default", "static"])
def test_every_route_simulates_the_same_plant(name, friction):
    rig = rig_preset("voice-coil", friction=friction).with_(**CASES[name])
    r = Reference(kind="smooth-sine", frequency_hz=1.0, amplitude_mm=10, duration_s=0.6).samples(TS)
    z = np.zeros(r.size)
    a = simulate_trial(rig, r, noise=z)
    b = simulate_trial(rig, r, noise=z, options=SimOptions(compiled=False))
    c = python_reference_trial(rig, r)
    assert np.max(np.abs(a.y_true - b.y_true)) <= 1e-12
    assert np.max(np.abs(a.y_true - c)) <= 1e-9


@pytest.mark.parametrize("name", sorted(CASES))
def test_frictionless_simulation_equals_the_lifted_loop_with_the_same_plant(name):
    rig = rig_preset("voice-coil", friction="none").with_(**CASES[name])
    r = Reference(kind="smooth-sine", frequency_hz=2.0, amplitude_mm=5, duration_s=0.8).samples(TS)
    u = 0.5 * np.sin(np.arange(r.size) * 0.05)
    t = simulate_trial(rig, r, u, noise=np.zeros(r.size), options=SimOptions(quantize=False))
    L = LiftedLoop.from_rig(rig, r.size)
    assert np.max(np.abs(t.y_true - (L.T_yr @ r + L.G @ u))) <= 1e-9
    assert np.max(np.abs(t.v - (L.T_vr @ r + L.T_vu @ u))) <= 1e-9
    # and the delay is really there: the first d samples of the response to u are zero
    d = CASES[name].get("delay_samples", 0)
    h = L.G.h
    assert np.all(h[: d + 1] == 0.0) and h[d + 1] != 0.0 or "series" in CASES[name]


def test_config_plant_table_and_refusals():
    raw = {"rig": {"preset": "voice-coil", "friction": "default"},
           "plant": {"delay_samples": 2, "series": {"num": list(_resonance()[0]), "den": list(_resonance()[1])}},
           "law": {"type": "plant-inversion"}, "task": {"reference": "smooth-sine:1:10", "duration_s": 1.0, "trials": 2}}
    cfg = parse_config(raw)
    assert cfg.plant.delay_samples == 2 and cfg.plant.series is not None and cfg.model.delay_samples == 0
    raw["plant"]["delay_samples"] = 40
    with pytest.raises(ConfigError, match=r"plant: the loop is unstable under feedback alone: closed-loop pole"):
        parse_config(raw)
    raw["plant"] = {"delay_samples": 2.0}
    with pytest.raises(ConfigError, match="plant.delay_samples"):
        parse_config(raw)
    raw["plant"] = {"series": {"num": [1.0], "den": [1.0, -1.2]}}  # an unstable filter
    with pytest.raises(NnilcError, match="plant: rig.series: expected a stable filter"):
        parse_config(raw)
    raw["plant"] = {"series": {"num": [1.0, 0.0, 0.0], "den": [1.0, 0.5]}}
    with pytest.raises(NnilcError, match="improper"):
        parse_config(raw)
    with pytest.raises(ParameterError, match="delay_samples"):
        rig_preset().with_(delay_samples=-1)
