"""Compiled simulator kernel cache: location, SHA-256 sidecar, rebuild of corrupt files, concurrent builds."""

import hashlib
import json
import os
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

import nnilc_opt.sim as sim
import nnilc_opt.sim.kernel as kernel
from nnilc_opt.plant import rig_preset
from nnilc_opt.signals import Reference

TS = 1e-3
pytestmark = pytest.mark.skipif(shutil.which(os.environ.get("CC", "gcc")) is None and shutil.which("cc") is None
                                or bool(os.environ.get("NNILC_OPT_NO_COMPILE")), reason="needs a C compiler")


def _fresh():
    """Forget the kernels loaded in this process, so the next trial goes through the cache again."""
    kernel.clear_loaded_kernels()


def _trial(rig, r):
    _fresh()
    return sim.simulate_trial(rig, r, seed=0)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "kernels"
    monkeypatch.setenv("NNILC_OPT_CACHE_DIR", str(d))
    monkeypatch.setattr(kernel, "REPORTED", set())
    _fresh()
    yield d
    _fresh()


def _libs(d: Path):
    return sorted(d.glob("nnilc_kernel_*.so"))


def _sidecar_ok(so: Path) -> bool:
    rec = so.with_name(so.name + ".sha256").read_text().split()
    return rec[0] == hashlib.sha256(so.read_bytes()).hexdigest() and rec[1] == so.name


def test_cache_dir_from_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("NNILC_OPT_CACHE_DIR", str(tmp_path / "x"))
    assert sim.kernel_cache_dir() == tmp_path / "x"
    monkeypatch.setenv("NNILC_OPT_CACHE_DIR", "")
    assert sim.kernel_cache_dir() == Path.home() / ".cache" / "nnilc_opt" / "kernels"
    monkeypatch.delenv("NNILC_OPT_CACHE_DIR")
    assert sim.kernel_cache_dir() == Path.home() / ".cache" / "nnilc_opt" / "kernels"


def test_build_records_sha256_sidecar(cache):
    r = Reference(duration_s=0.5).samples(TS)
    with warnings.catch_warnings():
        warnings.simplefilter("error", sim.KernelCacheWarning)  # a fresh build is not a corrupt file
        tr = _trial(rig_preset(friction="default"), r)
    (so,) = _libs(cache)
    assert _sidecar_ok(so)
    assert not list(cache.glob(".*.tmp")) and not list(cache.glob(".nnilc_load_*"))  # no temporary file left
    # readable by other users: a shared cache (mkstemp alone would leave 0600)
    assert {p.stat().st_mode & 0o777 for p in cache.iterdir() if not p.name.endswith(".lock")} == {0o644}
    vm = sim.simulate_trial(rig_preset(friction="default"), r, seed=0, options=sim.SimOptions(compiled=False))
    assert np.allclose(tr.y_true, vm.y_true, rtol=0, atol=1e-12)  # the compiled route really ran and agrees


@pytest.mark.parametrize("damage", ["truncate", "overwrite", "foreign", "no-sidecar"])
def test_corrupt_kernel_is_detected_and_rebuilt(cache, damage):
    rig = rig_preset(friction="static")
    r = Reference(duration_s=0.5).samples(TS)
    before = _trial(rig, r)
    (so,) = _libs(cache)
    good = so.read_bytes()
    if damage == "truncate":
        so.write_bytes(good[: len(good) // 3])
    elif damage == "overwrite":
        b = bytearray(good)
        b[len(b) // 2: len(b) // 2 + 64] = np.random.default_rng(0).bytes(64)
        so.write_bytes(bytes(b))
    elif damage == "foreign":
        # another valid library (the LuGre kernel) under this kernel's name
        _trial(rig_preset(friction="default"), r)
        other = next(p for p in _libs(cache) if p != so)
        so.write_bytes(other.read_bytes())
    else:
        so.with_name(so.name + ".sha256").unlink()
    assert so.read_bytes() != good or damage == "no-sidecar"
    with pytest.warns(sim.KernelCacheWarning, match="corrupt or foreign"):
        after = _trial(rig, r)
    assert so.read_bytes() == good  # rebuilt (gcc builds are reproducible here) and re-recorded
    assert _sidecar_ok(so)
    assert np.array_equal(after.y, before.y) and np.array_equal(after.y_true, before.y_true)
    # warned once: a second corruption of the same file in this process is rebuilt silently
    so.write_bytes(good[:100])
    with warnings.catch_warnings():
        warnings.simplefilter("error", sim.KernelCacheWarning)
        again = _trial(rig, r)
    assert np.array_equal(again.y, before.y) and _sidecar_ok(so)


def test_loaded_kernel_survives_later_damage_to_the_cache_file(cache):
    """The process runs a private copy of the verified bytes, not the shared file."""
    rig = rig_preset(friction="default")
    r = Reference(duration_s=0.5).samples(TS)
    before = _trial(rig, r)
    (so,) = _libs(cache)
    so.write_bytes(b"\0" * 16)
    still = sim.simulate_trial(rig, r, seed=0)  # same process, kernel already loaded: no crash, same numbers
    assert np.array_equal(still.y, before.y)


_CHILD = textwrap.dedent("""
    import json, os, sys, time, warnings
    from pathlib import Path
    warnings.simplefilter("error")  # any KernelCacheWarning fails the child
    import numpy as np
    from nnilc_opt.plant import rig_preset
    from nnilc_opt.signals import Reference
    from nnilc_opt.sim import simulate_trial
    barrier, me = Path(sys.argv[1]), sys.argv[2]
    (barrier / me).touch()
    t0 = time.time()
    while len(list(barrier.iterdir())) < 2 and time.time() - t0 < 60:
        time.sleep(0.002)
    r = Reference(duration_s=1.0).samples(1e-3)
    t1 = time.time()
    tr = simulate_trial(rig_preset(friction="static"), r, seed=3)  # generate, build or load, run
    print(json.dumps({"y": tr.y.tolist(), "y_true": tr.y_true.tolist(), "t": [t1, time.time()]}))
""")


def test_two_processes_build_concurrently_into_an_empty_cache(tmp_path):
    cache = tmp_path / "kernels"
    barrier = tmp_path / "barrier"
    barrier.mkdir()
    env = dict(os.environ, NNILC_OPT_CACHE_DIR=str(cache))
    env.pop("NNILC_OPT_NO_COMPILE", None)
    procs = [subprocess.Popen([sys.executable, "-c", _CHILD, str(barrier), f"p{i}"], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err
    a, b = (json.loads(out) for out, _ in outs)
    assert max(a["t"][0], b["t"][0]) < min(a["t"][1], b["t"][1])  # the two builds really overlapped
    assert a["y"] == b["y"] and a["y_true"] == b["y_true"]
    (so,) = _libs(cache)
    assert _sidecar_ok(so)
    assert not list(cache.glob("*.part"))
    # and the result is the one this process computes from the same cache
    old = os.environ.get("NNILC_OPT_CACHE_DIR")
    os.environ["NNILC_OPT_CACHE_DIR"] = str(cache)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", sim.KernelCacheWarning)
            _fresh()
            tr = sim.simulate_trial(rig_preset(friction="static"), Reference(duration_s=1.0).samples(TS), seed=3)
    finally:
        if old is None:
            del os.environ["NNILC_OPT_CACHE_DIR"]
        else:
            os.environ["NNILC_OPT_CACHE_DIR"] = old
        _fresh()
    assert np.array_equal(np.asarray(a["y"]), tr.y) and np.array_equal(np.asarray(a["y_true"]), tr.y_true)


# --------------------------------------------------------------------------- one kernel per structure
def _baked_outputs(rig, W, S0):
    """The trial through the compiled form that has the rig's numbers substituted as constants (the kernel
    before runtime parameters; its parameter input is a dummy): the reference of the bit-for-bit test."""
    import casadi as ca

    from nnilc_opt.sim.structure import params, structure

    opts = sim.SimOptions()
    st = structure(rig, opts.substeps, opts.quantize)
    pv = params(rig, opts.substeps)
    F = kernel.baked_step(st, tuple(pv))
    s, w, p = ca.SX.sym("s", F.size1_in(0)), ca.SX.sym("w", 3), ca.SX.sym("p", pv.size)
    baked = ca.Function("stepb", [s, w, p], F(s, w))
    k = kernel.compile_kernel(baked, F.size1_in(0))
    assert k is not None
    return k.run(S0, W, np.zeros(pv.size))[0]


BASES = {"lugre": ("voice-coil", "default"), "static": ("voice-coil", "static"), "none": ("voice-coil", "none"),
         "emps": ("emps", None)}


@pytest.mark.parametrize("name", sorted(BASES))
@pytest.mark.parametrize("variant", ["plain", "parallel", "delay3+resonance"])
def test_runtime_parameters_give_the_bits_of_the_baked_kernel(cache, name, variant):
    """The compiled kernel with the rig's numbers passed at run time computes what the compiled kernel with
    the numbers substituted as constants computes, to rounding: CasADi folds products of literal constants
    when it generates the baked form (``(x c1) c2`` becomes ``x (c1 c2)``), which the runtime form cannot;
    the C is compiled without fast-math, so nothing else may be reassociated or fused. Measured: bit for bit
    on the voice coil with LuGre and static friction, at most 4.5e-13 V on EMPS' 20 V command; bound 1e-12
    of each output's range."""
    from nnilc_opt.sim.structure import initial_state

    preset, fr = BASES[name]
    rig = rig_preset(preset) if fr is None else rig_preset(preset, friction=fr)
    if variant == "parallel":
        rig = rig.with_(architecture="parallel")
    elif variant == "delay3+resonance":
        w = 2 * np.pi * 150.0
        import scipy.signal as sig

        b, a = sig.cont2discrete(([w * w], [1, 2 * 0.02 * w, w * w]), rig.ts, method="zoh")[:2]
        rig = rig.with_(delay_samples=3, series=(tuple(np.ravel(b)), tuple(a)))
    N = 400
    t = np.arange(N) * rig.ts
    rng = np.random.default_rng(3)
    W = np.stack([10 * np.sin(2 * np.pi * 1.0 * t), 0.5 * np.sin(2 * np.pi * 2.3 * t),
                  0.01 * rng.standard_normal(N)], -1)[None]
    S0 = initial_state(rig)[None, :]
    got = kernel.run(rig, sim.SimOptions(), S0, W)[0]
    ref = _baked_outputs(rig, W, S0)
    scale = np.maximum(np.max(np.abs(ref), axis=0), 1.0)
    assert np.all(np.max(np.abs(got - ref), axis=0) <= 1e-12 * scale)


def test_plants_of_one_structure_share_one_compiled_kernel(cache):
    """A sweep over masses, dampers, gains, friction levels and limits compiles the simulator once; the
    batch of those plants in one call equals each plant's own trial bit for bit."""
    from nnilc_opt.sim.structure import initial_state, params, structure

    base = rig_preset("voice-coil", friction="default")
    r = Reference(kind="smooth-sine", frequency_hz=1.0, amplitude_mm=10, duration_s=0.5).samples(TS)
    import dataclasses

    rigs = [base.with_(actuator=dataclasses.replace(base.actuator, M=base.actuator.M * s, gain=base.actuator.gain / s))
            for s in (0.7, 0.9, 1.1, 1.3)]
    rigs += [base.with_(v_min=-1.0, v_max=1.0)]
    before = len(kernel.BUILDS)
    trials = [sim.simulate_trial(rg, r, seed=0) for rg in rigs]
    assert len(kernel.BUILDS) - before == 1 and len(_libs(cache)) == 1
    opts = sim.SimOptions()
    assert len({structure(rg, opts.substeps, opts.quantize) for rg in rigs}) == 1
    assert len({tuple(params(rg, opts.substeps)) for rg in rigs}) == len(rigs)
    k = kernel.kernel(structure(base, opts.substeps, opts.quantize))
    from nnilc_opt.sim.trial import sensor_noise

    W = np.stack([np.stack([r, np.zeros(r.size), sensor_noise(rg, r.size, 0, None)], -1) for rg in rigs])
    O = k.run(np.stack([initial_state(rg) for rg in rigs]), W, np.stack([params(rg, opts.substeps) for rg in rigs]))
    for b, tr in enumerate(trials):
        assert np.array_equal(O[b], kernel.run(rigs[b], opts, initial_state(rigs[b])[None, :], W[b:b + 1])[0])
        assert np.all(np.isfinite(tr.y))
    assert len(kernel.BUILDS) - before == 1
