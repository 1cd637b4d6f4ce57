"""Run the test suite as another CPU of this kind would, or under load: ``make test-portable``.

A test that pins the last bits of vectorized math (an arg-max of a flat function, a 1e-15
tolerance through an FFT or an eigen-solver) passes on one processor and fails on the next,
because numpy, OpenBLAS and torch each pick their SIMD kernels by CPU at run time. This script
narrows those choices on the machine it runs on, so such a test fails here first:

``noavx512``
    numpy's dispatch without AVX-512 (``NPY_DISABLE_CPU_FEATURES`` = every dispatch target of
    this numpy that needs AVX-512, read from ``numpy._core._multiarray_umath.__cpu_dispatch__``),
    OpenBLAS forced to its ``Haswell`` kernels (``OPENBLAS_CORETYPE``), torch to ``avx2``
    (``ATEN_CPU_CAPABILITY``): an AVX2 machine such as an AMD EPYC without AVX-512.
``noavx2``
    also without AVX2/FMA3 in numpy, OpenBLAS on ``SandyBridge``, torch on its ``default``
    (no-SIMD-dispatch) kernels: an older x86-64 machine.
``load``
    the normal kernels, with two busy-loop processes (``python -c "while True: pass"``) on the
    two cores for the whole run: every real-time wait (serial rig on a pty, kill and resume,
    Dask clusters, timeouts) must still pass.
``all``
    the three above, one after the other (the default).

Each mode prints the kernels it actually got (numpy's active dispatch targets, OpenBLAS's core
name, torch's CPU capability) before the run, and refuses to run if the narrowing did not take
effect where the CPU has the feature (a numpy that renamed its dispatch targets, say).

Usage::

    python tests/portability.py [noavx512|noavx2|load|all] [-- PYTEST_ARGS...]

Without PYTEST_ARGS, the suite runs as ``make test`` runs it (``-q -m "not slow" -n 2``). The exit
status is the first non-zero pytest status, else 0.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MODES = ("noavx512", "noavx2", "load")
DEFAULT_PYTEST = ["-q", "-m", "not slow", "-n", "2"]  # as make test runs it

_PROBE = r"""
import ctypes, glob, json, os
import numpy as np
from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
core = None
libdir = os.path.dirname(np.__file__) + ".libs"
for lib in sorted(glob.glob(os.path.join(libdir, "libscipy_openblas*"))):
    h = ctypes.CDLL(lib)
    for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
        f = getattr(h, name, None)
        if f is not None:
            f.restype = ctypes.c_char_p
            core = f().decode()
            break
try:
    import torch
    cap = torch.backends.cpu.get_cpu_capability()
except Exception as exc:  # torch is optional
    cap = f"unavailable ({type(exc).__name__})"
print(json.dumps({"dispatch": list(__cpu_dispatch__),
                  "active": [k for k in __cpu_dispatch__ if __cpu_features__.get(k)],
                  "hardware": sorted(k for k, v in __cpu_features__.items() if v),
                  "openblas_core": core, "torch_capability": cap}))
"""


def _probe(env: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _needs(target: str, avx512: bool) -> bool:
    """Whether numpy's dispatch target ``target`` is turned off in mode ``noavx512`` (``avx512``) or ``noavx2``.

    Names of numpy 2.4 (``X86_V3`` = AVX2/FMA3 level, ``X86_V4`` and ``AVX512_*`` = AVX-512) and of
    numpy 1.x (``AVX2``, ``FMA3``, ``AVX512F``, ``AVX512_SKX``, ...); ``noavx2`` also turns off AVX-512,
    which needs AVX2.
    """
    t = target.upper()
    wide = "AVX512" in t or t == "X86_V4"
    return wide if avx512 else (wide or t == "X86_V3" or "AVX2" in t or "FMA3" in t)


def mode_env(mode: str, base: dict | None = None) -> dict:
    """The environment of one mode (see the module docstring)."""
    env = dict(os.environ if base is None else base)
    if mode == "load":
        return env
    dispatch = _probe(env)["dispatch"]
    avx512 = mode == "noavx512"
    env["NPY_DISABLE_CPU_FEATURES"] = " ".join(t for t in dispatch if _needs(t, avx512))
    env["OPENBLAS_CORETYPE"] = "Haswell" if avx512 else "SandyBridge"
    env["ATEN_CPU_CAPABILITY"] = "avx2" if avx512 else "default"
    return env


def _check_narrowed(mode: str, info: dict) -> None:
    if mode == "load":
        return
    avx512 = mode == "noavx512"
    left = [t for t in info["active"] if _needs(t, avx512)]
    if left:
        raise SystemExit(f"portability: {mode}: numpy still dispatches {left}; NPY_DISABLE_CPU_FEATURES had no effect")
    want = "haswell" if avx512 else "sandybridge"
    if info["openblas_core"] and info["openblas_core"].lower() != want:
        raise SystemExit(f"portability: {mode}: OpenBLAS runs {info['openblas_core']!r}, not {want!r}")


def run_mode(mode: str, pytest_args: list[str]) -> int:
    env = mode_env(mode)
    info = _probe(env)
    _check_narrowed(mode, info)
    shown = {k: env.get(k, "") for k in ("NPY_DISABLE_CPU_FEATURES", "OPENBLAS_CORETYPE", "ATEN_CPU_CAPABILITY")}
    print(f"== portability mode {mode}: {shown}", flush=True)
    print(f"   numpy dispatch active: {info['active']}; OpenBLAS core: {info['openblas_core']}; "
          f"torch: {info['torch_capability']}", flush=True)
    burners = []
    if mode == "load":
        burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]
        print(f"   {len(burners)} busy-loop processes on the cores", flush=True)
    t0 = time.monotonic()
    try:
        rc = subprocess.call([sys.executable, "-m", "pytest", *pytest_args], cwd=REPO, env=env)
    finally:
        for b in burners:
            b.kill()
            b.wait()
    print(f"== portability mode {mode}: pytest exit {rc} in {time.monotonic() - t0:.0f} s", flush=True)
    return rc


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = DEFAULT_PYTEST
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    which = argv[0] if argv else "all"
    if which not in (*MODES, "all") or len(argv) > 1:
        print(f"usage: python tests/portability.py [{'|'.join(MODES)}|all] [-- PYTEST_ARGS...]", file=sys.stderr)
        return 2
    first = 0
    for mode in MODES if which == "all" else (which,):
        rc = run_mode(mode, extra)
        first = first or rc
    return first


if __name__ == "__main__":
    sys.exit(main())
