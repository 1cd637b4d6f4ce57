"""The compiled simulator kernel: C code generation, compilation, the verified disk cache, the build lock.

The per-sample step function (:func:`nnilc_opt.sim.step.step_function`) is built symbolically
in CasADi with the rig's numbers as a runtime parameter vector (:func:`param_step`; layout
:func:`nnilc_opt.sim.structure.params`), generated as C, and run by a small C driver (a loop
over the samples, an OpenMP loop over the trials of a batch, each trial with its own
parameter vector) compiled once per :class:`~nnilc_opt.sim.structure.Structure` -- not once
per plant: a sweep over plants of one structure compiles once -- and cached (directory
``$NNILC_OPT_CACHE_DIR``, default ``~/.cache/nnilc_opt/kernels``; the library's SHA-256 is
recorded in a sidecar at build time and checked on the exact bytes that are loaded; see
:func:`compile_kernel`); without a C compiler the same function runs as a CasADi
``mapaccum`` in its virtual machine (see ``docs/rig-model.md`` for the choice and the
measured times).

Passing the numbers at run time gives the same bits as compiling them in: CasADi's generated
code performs the same IEEE operations on a parameter read from memory as on a literal, and
``-O2`` without fast-math may not reorder or fuse them (tested against the baked form,
:func:`baked_step`, on every friction kind and option of ``tests/test_plant_options.py``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from ..atomic import atomic_write_bytes
from ..errors import ConfigError, SolverError
from ..plant import Rig
from .step import step_function
from .structure import Structure, params, structure

if TYPE_CHECKING:  # pragma: no cover
    from .trial import SimOptions

__all__ = ["CFLAGS", "KernelCacheWarning", "REPORTED", "kernel_cache_dir", "CompiledKernel", "compile_kernel",
           "param_step", "baked_step", "kernel", "clear_loaded_kernels", "run", "BUILDS"]

#: C compiler flags of the kernel (no fast-math: floor, comparisons and NaN must keep IEEE semantics).
CFLAGS = ("-O2", "-shared", "-fPIC", "-fopenmp")


class KernelCacheWarning(RuntimeWarning):
    """A cached simulator kernel failed its SHA-256 check (corrupt or foreign file) and was rebuilt."""


def kernel_cache_dir() -> Path:
    """Directory of the compiled simulator kernels.

    ``$NNILC_OPT_CACHE_DIR`` when set (and not empty), else ``~/.cache/nnilc_opt/kernels``.
    Read on every kernel build, so it can be changed at run time (tests use a temporary one).
    """
    d = os.environ.get("NNILC_OPT_CACHE_DIR")
    return Path(d).expanduser() if d else Path.home() / ".cache" / "nnilc_opt" / "kernels"


_DRIVER = r"""
#include <string.h>
/* Trial driver: runs the CasADi-generated step function over N samples for B trials.
   W is (B, N, 3) row-major [r, u, noise]; O is (B, N, 5); S0 is (B, NS); P is (B, NP), the
   runtime parameters of each trial's plant. */
int nnilc_run(int N, int B, int NP, const double* P, const double* S0, const double* W, double* O) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  stepb_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  int fail = 0;
  #pragma omp parallel for if(B > 1) reduction(|:fail) schedule(static)
  for (int b = 0; b < B; ++b) {
    double s[NS], sn[NS];
    const casadi_real* arg[sz_arg > 3 ? sz_arg : 3];
    casadi_real* res[sz_res > 2 ? sz_res : 2];
    casadi_int iw[sz_iw + 1];
    casadi_real w[sz_w + 1];
    memcpy(s, S0 + (long)b * NS, sizeof(double) * NS);
    for (int k = 0; k < N; ++k) {
      long idx = (long)b * N + k;
      arg[0] = s; arg[1] = W + 3 * idx; arg[2] = P + (long)b * NP;
      res[0] = sn; res[1] = O + 5 * idx;
      if (stepb(arg, res, iw, w, 0)) { fail = 1; break; }
      memcpy(s, sn, sizeof(double) * NS);
    }
  }
  return fail;
}
"""

#: Kernels compiled by this process (their cache file names): a sweep or a test reads how many
#: builds it caused.
BUILDS: list[str] = []


class CompiledKernel:
    """The CasADi-generated C step function with a C loop over samples and an OpenMP loop over trials.

    Justification (docs/rig-model.md): CasADi's ``mapaccum`` evaluates a whole trial, but its nested
    map structure and the DM conversion of its inputs and outputs cost more than the integration
    itself; a 30-line driver around the generated step function removes both.
    """

    def __init__(self, lib, ns: int, n_params: int):
        import ctypes

        self._fn = lib.nnilc_run
        self._fn.restype = ctypes.c_int
        P = ctypes.POINTER(ctypes.c_double)
        self._fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int, P, P, P, P]
        self._ptr = lambda a: a.ctypes.data_as(P)
        self.ns = ns
        self.n_params = n_params
        self._lib = lib

    def run(self, S0: np.ndarray, W: np.ndarray, P: np.ndarray) -> np.ndarray:
        """``S0`` (B, ns), ``W`` (B, N, 3), parameters ``P`` (B, n_params) or (n_params,) for every
        trial -> outputs (B, N, 5)."""
        S0 = np.ascontiguousarray(S0, dtype=np.float64)
        W = np.ascontiguousarray(W, dtype=np.float64)
        B, N, _ = W.shape
        P = np.ascontiguousarray(np.broadcast_to(np.asarray(P, np.float64), (B, self.n_params)))
        if S0.shape != (B, self.ns):
            raise SolverError(f"simulator kernel: S0: expected shape {(B, self.ns)}, got {S0.shape}")
        O = np.empty((B, N, 5))
        if self._fn(int(N), int(B), int(self.n_params), self._ptr(P), self._ptr(S0), self._ptr(W),
                    self._ptr(O)) != 0:
            raise SolverError("simulator kernel: the generated step function reported an evaluation error")
        return O


_SIDECAR = ".sha256"
#: Cache files already reported as corrupt or foreign in this process (each is reported once;
#: tests replace the set to see the warning again).
REPORTED: set[str] = set()


def _sidecar(so: Path) -> Path:
    return so.with_name(so.name + _SIDECAR)


def _verified_bytes(so: Path) -> bytes | None:
    """The bytes of ``so`` if their SHA-256 equals the one recorded in its sidecar, else ``None``."""
    try:
        data = so.read_bytes()
        recorded = _sidecar(so).read_text().split()[0]
    except (OSError, IndexError, UnicodeDecodeError):
        return None
    return data if hashlib.sha256(data).hexdigest() == recorded else None


@contextmanager
def _build_lock(path: Path):
    """Exclusive advisory lock (``flock``) held while one process builds a kernel; a no-op where
    ``fcntl`` does not exist (the atomic publication below still keeps readers safe)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    with open(path, "a+b") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _load_private_copy(data: bytes, where: Path):
    """``dlopen`` a process-private copy of verified bytes (unlinked once loaded).

    Loading the cache file itself would leave a gap between the check and the load, and a
    later truncation or overwrite of the shared file would change the mapped code under the
    running process; the private copy is exactly the bytes whose hash was checked.
    """
    import ctypes

    last = None
    for d in (where, Path(tempfile.gettempdir())):
        try:
            fd, path = tempfile.mkstemp(dir=d, prefix=".nnilc_load_", suffix=".so")
        except OSError as exc:
            last = exc
            continue
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            return ctypes.CDLL(path)
        except OSError as exc:
            last = exc
        finally:
            try:
                os.unlink(path)
            except OSError:
                pass
    raise last if last is not None else OSError("no directory to load the kernel from")


def compile_kernel(step: ca.Function, ns: int) -> CompiledKernel | None:
    """Generate C for ``step`` (inputs: state, sample inputs, parameters) plus the driver, compile once
    (cached by source hash), load it.

    Cache protocol (directory :func:`kernel_cache_dir`): the library
    ``nnilc_kernel_<source hash>.so`` has a sidecar ``<name>.so.sha256`` (``sha256sum``
    format) holding the SHA-256 of the library, written at build time. Before loading, the
    library's bytes are hashed and compared with the sidecar; a missing sidecar, a truncated,
    overwritten or foreign library fails the check, is reported once per process
    (:class:`KernelCacheWarning`) and rebuilt. Builds run under an exclusive lock file
    (``.<name>.lock``), re-check the cache after taking it (another process may have just
    built the kernel), compile in a private temporary directory and publish the library and
    then the sidecar each by ``os.replace`` of a temporary file in the cache directory, so a
    concurrent reader sees either the old or the new file, never a partial one.

    Returns ``None`` when no C compiler is available (or ``NNILC_OPT_NO_COMPILE`` is set), or
    the cache directory cannot be used; callers then use CasADi's virtual machine (same numbers,
    slower).
    """
    if os.environ.get("NNILC_OPT_NO_COMPILE"):
        return None
    cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if cc is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator("stepb.c", {"with_header": False})
        cg.add(step)
        cg.generate(tmp + os.sep)
        src = Path(tmp, "stepb.c").read_bytes() + f"\n#define NS {ns}\n".encode() + _DRIVER.encode()
        digest = hashlib.sha256(src + ca.__version__.encode() + " ".join(CFLAGS).encode()).hexdigest()[:20]
        d = kernel_cache_dir()
        so = d / f"nnilc_kernel_{digest}.so"
        data = _verified_bytes(so)
        if data is None:
            try:
                d.mkdir(parents=True, exist_ok=True)
                with _build_lock(d / f".{so.name}.lock"):
                    data = _verified_bytes(so)
                    if data is None:
                        if (so.exists() or _sidecar(so).exists()) and str(so) not in REPORTED:
                            REPORTED.add(str(so))
                            why = ("does not match the SHA-256 recorded in" if _sidecar(so).exists()
                                   else "has no SHA-256 sidecar") + f" {_sidecar(so).name}"
                            warnings.warn(f"simulator kernel cache: {so} {why} (corrupt or foreign file); "
                                          f"rebuilding it", KernelCacheWarning, stacklevel=2)
                        Path(tmp, "kernel.c").write_bytes(src)
                        # relative names and cwd=tmp: the library does not embed the random temp path
                        subprocess.run([cc, *CFLAGS, "kernel.c", "-o", "kernel.so"], check=True,
                                       capture_output=True, timeout=120, cwd=tmp)
                        data = Path(tmp, "kernel.so").read_bytes()
                        BUILDS.append(so.name)
                        # 0644: mkstemp's 0600 would hide a shared cache from other users
                        atomic_write_bytes(so, data, what="kernel cache", mode=0o644)
                        atomic_write_bytes(_sidecar(so), f"{hashlib.sha256(data).hexdigest()}  {so.name}\n".encode(),
                                           what="kernel cache", mode=0o644)
            except (OSError, subprocess.SubprocessError, ConfigError):  # no cache: the caller falls back
                return None
    try:
        return CompiledKernel(_load_private_copy(data, d), ns, int(step.size1_in(2)))
    except OSError:
        return None


@lru_cache(maxsize=128)
def param_step(st: Structure) -> ca.Function:
    """The step function ``(s, w, p) -> (s_next, out)`` of structure ``st``, the rig's numbers ``p`` at run time."""
    F = step_function(st)
    s = ca.SX.sym("s", F.size1_in(0))
    w = ca.SX.sym("w", 3)
    p = ca.SX.sym("p", F.size1_in(2))
    out = F(s, w, p)
    return ca.Function("stepb", [s, w, p], list(out[:2]))


def baked_step(st: Structure, pvals: tuple) -> ca.Function:
    """The step function with the rig's numbers substituted as constants (the form before runtime
    parameters; kept as the reference the runtime-parameter kernel is tested against)."""
    F = step_function(st)
    s = ca.SX.sym("s", F.size1_in(0))
    w = ca.SX.sym("w", 3)
    out = F(s, w, ca.DM(list(pvals)))
    return ca.Function("stepb", [s, w], list(out[:2]))


@lru_cache(maxsize=128)
def kernel(st: Structure) -> CompiledKernel | None:
    """The compiled kernel of structure ``st`` (one per structure, whatever the plant's numbers)."""
    step = param_step(st)
    return compile_kernel(step, step.size1_in(0))


def clear_loaded_kernels() -> None:
    """Forget the kernels loaded in this process, so the next trial goes through the disk cache again."""
    kernel.cache_clear()


@lru_cache(maxsize=64)
def _vm_trial_function(st: Structure, N: int) -> ca.Function:
    """Whole-trial function (s0, W, p) -> (S, O) in CasADi's virtual machine (no compiler needed)."""
    F = param_step(st)
    acc = F.mapaccum("trial", N)  # s accumulated; w and p mapped (p given once: broadcast to every sample)
    return acc


def run(rig: Rig, options: "SimOptions", S0: np.ndarray, W: np.ndarray) -> np.ndarray:
    """Outputs (B, N, 5) for initial states S0 (B, ns) and inputs W (B, N, 3)."""
    st, pv = structure(rig, options.substeps, options.quantize), params(rig, options.substeps)
    k = kernel(st) if options.compiled else None
    if k is not None:
        return k.run(S0, W, pv)
    B, N, _ = W.shape
    F = _vm_trial_function(st, N)
    out = np.empty((B, N, 5))
    for b in range(B):
        _, O = F(S0[b], W[b].T, pv)
        out[b] = np.asarray(O).T
    return out
