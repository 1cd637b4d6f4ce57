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
