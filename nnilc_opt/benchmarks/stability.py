"""Benchmarks of the stability check, :mod:`nnilc_opt.stability` (group ``stability``).

Cases ``check-structured`` (the matrix-free check at N = 6000 against the dense route at N = 1500),
``check-memory`` (tracemalloc peak at N = 6000 against N = 3000) and ``check-robust`` (an 81-member
uncertainty set against the plain check), all measured in the same run.
"""

from __future__ import annotations

import time

import numpy as np


def _dense_route(model, law, N: int) -> dict:
    """The dense route: explicit G, L, Q matrices, ``np.linalg.svd`` and ``np.linalg.eigvals`` of T."""
    from ..stability.operators import law_q

    ws = law.prepare(model, N)
    Gd = ws.loop.G.dense()
    eye = np.eye(N)
    Ld = np.column_stack([law.learning_operator(ws, eye[:, i]) for i in range(N)])
    q = law_q(law, ws)
    Qd = q.dense(N) if q is not None else eye
    T = Qd @ (eye - Ld @ Gd)
    s = np.linalg.svd(T, compute_uv=False)
    ev = np.linalg.eigvals(T)
    return {"lifted_norm": float(s[0]), "spectral_radius": float(np.max(np.abs(ev)))}


def _cases(quick: bool) -> list[dict]:
    """Benchmarks of the stability check (about 30-60 s on 2 cores; ``quick`` changes nothing: the cases are
    defined at N = 6000).

    * ``check-structured`` : full :func:`check` at N = 6000 (voice-coil rig, plant
      inversion β = 0.8, 4th-order 70 Hz zero-phase Butterworth Q), median of 3,
      against the dense route (dense matrices, ``np.linalg.svd`` and ``eigvals``) at
      N = 1500, measured in the same run; ``ratio = baseline / structured``.
    * ``check-memory`` : tracemalloc peak of the structured check at N = 3000 and 6000
      (``ratio`` = peak(6000) / peak(3000); O(N) gives about 2).
    * ``check-robust`` : the same check with an 81-member grid uncertainty set at N = 6000.
    """
    import tracemalloc

    from ..filters import QFilter
    from ..laws import PlantInversionILC
    from ..plant import rig_preset
    from ..stability import UncertaintySet, check

    rig = rig_preset("voice-coil", friction="none")
    law = PlantInversionILC(beta=0.8, q=QFilter.butterworth(4, 70.0, rig.ts, zero_phase=True))

    def timed(fn, reps):
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts))

    check(rig, law, 1000)  # warm-up (imports, FFT plans)
    t_struct = timed(lambda: check(rig, law, 6000), 3)
    t_dense = timed(lambda: _dense_route(rig, law, 1500), 1)
    out = [{"name": "check-structured", "n": 6000, "median_s": t_struct, "baseline": "dense svd+eigvals, N=1500",
            "baseline_median_s": t_dense, "ratio": t_dense / t_struct}]
    peaks = {}
    for n in (3000, 6000):
        tracemalloc.start()
        check(rig, law, n)
        peaks[n] = tracemalloc.get_traced_memory()[1] / 2 ** 20
        tracemalloc.stop()
    out.append({"name": "check-memory", "n": 6000, "median_s": t_struct, "baseline": "tracemalloc peak at N=3000 (MiB)",
                "baseline_median_s": None, "ratio": peaks[6000] / peaks[3000], "peak_mib": peaks[6000],
                "peak_mib_n3000": peaks[3000], "dense_T_mib_n6000": 6000 * 6000 * 8 / 2 ** 20})
    unc = UncertaintySet(M=0.3, C=0.3, Ks=0.0, gain=0.3, max_delay=2)
    t_rob = timed(lambda: check(rig, law, 6000, uncertainty=unc), 1)
    out.append({"name": "check-robust", "n": 6000, "median_s": t_rob, "baseline": "check-structured (no uncertainty)",
                "baseline_median_s": t_struct, "ratio": t_rob / t_struct, "members": len(unc.members(rig))})
    return out


GROUPS = [("stability", _cases)]
