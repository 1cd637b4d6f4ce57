"""Figures of a :class:`~nnilc_opt.stability.StabilityReport` (the ``--plot DIR`` of ``nnilc-opt check``).

Four PNG files, drawn on matplotlib ``Figure`` objects with the Agg canvas (no pyplot,
no global backend switch, nothing happens at import):

* ``stability_bode.png``: :math:`|1 - LG|` against :math:`1/|Q|` (their crossing is
  where the pointwise condition fails), with :math:`|Q(1 - LG)|` and the unit level;
* ``stability_nyquist.png``: :math:`Q(1 - LG)` over :math:`[0, \\pi/t_s]` with the unit circle;
* ``stability_singular_values.png``: the top singular values of the lifted trial map
  (Lanczos) against the frequency-sampled magnitude :math:`|T(e^{j\\omega_i})|` sorted,
  the singular-value distribution of a Toeplitz operator for large ``N``;
* ``stability_robust.png`` (with an uncertainty set): nominal and worst-case
  :math:`|Q(1 - LG)|` and the envelope over the set.

Plotting reads the report; it computes nothing new.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_report"]


def _fig(w=7.0, h=4.5):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=110)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, ax, path: Path, paths: list[Path], which: str = "both") -> None:
    """Grid, legend, write ``path`` and add it to ``paths`` (every figure of :func:`plot_report` ends so)."""
    ax.grid(True, which=which, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    from ..atomic import save_figure

    save_figure(fig, path)
    paths.append(path)


def _ylim(ax, *curves, floor=1e-4, cap=1e4):
    """Clip the magnitude axis to the region that matters for |.| < 1 (low-pass curves fall to 1e-70)."""
    vals = np.concatenate([np.ravel(np.asarray(c, float)) for c in curves])
    vals = vals[np.isfinite(vals) & (vals > 0)]
    top = min(cap, max(10.0, 2.0 * float(vals.max()) if vals.size else 10.0))
    ax.set_ylim(floor, top)


def _pos(f, *ys):
    m = f > 0
    return (f[m],) + tuple(np.asarray(y)[m] for y in ys)


def plot_report(report, out_dir) -> list[Path]:
    """Write the stability figures of ``report`` into ``out_dir`` (created if needed).

    Parameters
    ----------
    report : StabilityReport
    out_dir : str or Path

    Returns
    -------
    list of Path
        The files written, in the order bode, nyquist, singular values, robust (if any).
    """
    from ..errors import ConfigError

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"plot dir: cannot create {str(out)!r}: {exc}") from None
    fr = report.frequency
    f = fr.freqs_hz
    one_m = np.abs(1 - fr.L * fr.G)
    qabs = np.abs(fr.Q)
    with np.errstate(divide="ignore"):
        invq = np.where(qabs > 0, 1.0 / np.maximum(qabs, 1e-300), np.inf)
    tabs = np.abs(fr.T)
    title = f"{report.law}, N = {report.N}, {report.architecture}"
    paths = []

    # --- Bode: |1 - LG| vs 1/|Q|
    fig = _fig()
    ax = fig.add_subplot(1, 1, 1)
    ff, a, b, c = _pos(f, one_m, np.minimum(invq, 1e6), tabs)
    ax.loglog(ff, a, label="|1 - L G|")
    ax.loglog(ff, b, label="1 / |Q| (effective Q)")
    ax.loglog(ff, c, "--", label="|Q (1 - L G)|")
    ax.axhline(1.0, color="k", lw=0.8)
    _ylim(ax, a, c)
    if fr.worst_frequency_hz > 0:
        ax.axvline(fr.worst_frequency_hz, color="r", lw=0.8, ls=":")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("magnitude")
    ax.set_title(f"{title}\nsup|Q(1-LG)| = {fr.frequency_sup:.4g} at {fr.worst_frequency_hz:.4g} Hz")
    _save(fig, ax, out / "stability_bode.png", paths)

    # --- Nyquist of Q(1 - LG) with the unit circle
    fig = _fig(5.5, 5.5)
    ax = fig.add_subplot(1, 1, 1)
    th = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(th), np.sin(th), "k", lw=0.8, label="unit circle")
    ax.plot(fr.T.real, fr.T.imag, label="Q(1 - LG), 0 .. Nyquist")
    i = int(np.argmin(np.abs(f - fr.worst_frequency_hz)))
    ax.plot(fr.T.real[i], fr.T.imag[i], "ro", label=f"worst, {fr.worst_frequency_hz:.4g} Hz")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("Re")
    ax.set_ylabel("Im")
    ax.set_title(title)
    _save(fig, ax, out / "stability_nyquist.png", paths, which="major")

    # --- singular values of T
    fig = _fig()
    ax = fig.add_subplot(1, 1, 1)
    lf = report.lifted
    n = lf.n
    sorted_mag = np.sort(tabs)[::-1]
    idx = np.linspace(0, n - 1, sorted_mag.size)
    ax.semilogy(idx + 1, np.maximum(sorted_mag, 1e-300), lw=1.0, label="|T(e^{jw})| sorted (Toeplitz distribution)")
    sv = np.asarray(lf.singular_values)
    ax.semilogy(np.arange(1, sv.size + 1), np.maximum(sv, 1e-300), "o", ms=4, label="top singular values (Lanczos)")
    ax.axhline(1.0, color="k", lw=0.8)
    _ylim(ax, sv, sorted_mag, floor=1e-6)
    ax.set_xscale("log")
    ax.set_xlabel("index")
    ax.set_ylabel("singular value")
    ax.set_title(f"{title}\n||T|| = {lf.lifted_norm:.6g}, rho(T) = {lf.spectral_radius:.6g} ({lf.spectral_radius_method})")
    _save(fig, ax, out / "stability_singular_values.png", paths)

    # --- robust worst case
    rb = report.robust
    if rb is not None:
        fig = _fig()
        ax = fig.add_subplot(1, 1, 1)
        fr_, tn, tw, te = _pos(rb.freqs_hz, np.abs(rb.T_nominal), np.abs(rb.T_worst), rb.T_envelope)
        ax.loglog(fr_, np.minimum(te, 1e6), color="0.7", lw=3, label=f"envelope over {rb.n_members} members")
        ax.loglog(fr_, tn, label="nominal")
        ax.loglog(fr_, np.minimum(tw, 1e6), "--", label="worst member")
        ax.axhline(1.0, color="k", lw=0.8)
        _ylim(ax, tn, np.minimum(te, 1e6))
        wp = rb.worst_frequency_parameters
        ax.set_title(f"{title}: |Q(1 - LG)| over the uncertainty set\nworst: dM={wp.get('dM', 0):+.2f} dC={wp.get('dC', 0):+.2f} "
                     f"dKs={wp.get('dKs', 0):+.2f} dgain={wp.get('dgain', 0):+.2f} delay={wp.get('delay', 0)}; "
                     f"sup = {rb.worst_frequency_sup:.4g}", fontsize=9)
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("|Q(1 - LG)|")
        _save(fig, ax, out / "stability_robust.png", paths)
    return paths
