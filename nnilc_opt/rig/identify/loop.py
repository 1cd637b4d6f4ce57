r"""Identification of the common lab loop: a rigid body with friction behind a known controller.

From fixed-controller trials of a position loop (any :class:`~nnilc_opt.plant.Controller`: a PI,
a PID, the EMPS cascade, a PI + lead), :func:`identify_loop` estimates the rigid-body parameters
and the friction of

.. math::

    M \ddot x + C \dot x + K_s x + F_f(\dot x) = g\, v_{\mathrm{eff}}, \qquad
    v_{\mathrm{eff}} = S(z)\, z^{-d}\, v_{\mathrm{applied}},

where :math:`S(z)` is the base rig's ``series`` filter, :math:`d` its ``delay_samples`` and
:math:`g` its ``gain`` (N/V). Friction models (``friction=``):

=============  ===============================================================  ==================
``"none"``     :math:`F_f = 0`                                                  --
``"offset"``   :math:`F_f = F_0`                                                ``offset``
``"coulomb"``  :math:`F_f = F_c \operatorname{sign}\dot x`                      ``Fc``
``"static"``   :math:`F_f = F_c \operatorname{sign}\dot x + F_0`                ``Fc, offset``
``"stribeck"`` :math:`F_f = [F_c + (F_s - F_c) e^{-(|\dot x|/v_s)^2}]\operatorname{sign}\dot x + F_0`
                                                                                ``Fc, Fs, vs, offset``
=============  ===============================================================  ==================

The viscous term is always ``C`` (the actuator's damping): there is no separate ``Fv``.

**Gain and mass.** From position data alone only the ratios :math:`M/g, C/g, K_s/g, F/g` are
identifiable (multiplying every parameter and the gain by the same factor leaves the loop
unchanged). The gain is therefore taken as known from the base rig (``gain_known=True``, the
default); ``gain_known=False`` fits the gain instead, with ``M`` fixed to the base rig's value
(``M`` is then dropped from ``fit``).

**Method: IDIM-LS and IDIM-IV** (M. Gautier, A. Janot, P.-O. Vandanjon, "A new closed-loop
output error method for parameter identification of robot dynamics", IEEE Trans. Control Syst.
Technol. 21(2), 2013; A. Janot, P.-O. Vandanjon, M. Gautier, "A generic instrumental variable
approach for industrial robot identification", IEEE TCST 22(1), 2014). The inverse model is linear
in the parameters, :math:`y = \Phi\theta + \varepsilon`, with

* the position low-passed by a zero-phase Butterworth :math:`H` (4th order, ``filtfilt``) at
  the cut-off :math:`f_c = f_s / 20` (= 0.1 of the Nyquist frequency, the automatic choice from
  ``ts``: 100 Hz at 2 kHz, 25 Hz at 500 Hz; ``cutoff_hz=`` overrides it);
* the derivatives by central differences *at the middle of each sampling interval* (the force
  ``g v_eff[k]`` is held on :math:`[t_k, t_{k+1})`, so the exact relation is between interval
  means): :math:`\hat{\dot x}_{k+1/2} = (\hat x_{k+1} - \hat x_k)/t_s` (the interval mean of
  :math:`\dot x`), the node velocity :math:`\hat{\dot x}(t_k) = (-\hat{\dot x}_{k-3/2} + 7\hat{\dot x}_{k-1/2}
  + 7\hat{\dot x}_{k+1/2} - \hat{\dot x}_{k+3/2})/12` (4th order), :math:`\hat{\ddot x}_{k+1/2} =
  (\hat{\dot x}(t_{k+1}) - \hat{\dot x}(t_k))/t_s` (the interval mean of :math:`\ddot x`; the plain
  central difference underestimates it by :math:`1 - \operatorname{sinc}(\omega t_s/2)\cos(\omega t_s/2)`,
  0.35 % at 11.5 Hz and 500 Hz, a bias of the same size in ``M``),
  :math:`\hat x_{k+1/2} = (\hat x_k + \hat x_{k+1})/2`;
* *the same* filter :math:`H` applied to the force and to the friction columns
  (:math:`H\,\mathrm{sign}(\hat{\dot x})`), so the linear part of the equation holds exactly for the
  filtered signals (:math:`H` commutes with differentiation);
* with a Coulomb term, the samples whose speed is below 2 % of the trial's peak speed, and
  every sample within :math:`2/f_c` of one (the reach of the filter), left out, as are
  :math:`3/f_c` at each end of a trial: sticking is not Coulomb friction, and the filter spreads a
  reversal over its neighbours.

IDIM-LS: :math:`\hat\theta_{LS} = (\Phi^\top\Phi)^{-1}\Phi^\top y`. In closed loop the sensor
noise reaches the force through the controller, so the noise in :math:`\Phi` and in :math:`y` are
correlated and LS is biased. IDIM-IV removes the bias: the instruments :math:`Z` are the same
columns computed from the *simulated* position of the identified model in closed loop with the
known controller under the logged reference (noise-free, :func:`nnilc_opt.sim.simulate_trial`),
:math:`\hat\theta_{IV} = (Z^\top\Phi)^{-1} Z^\top y`, iterated (``iv_iterations``, default 3) with the
model of the previous step.

**Confidence intervals.** :math:`\hat\theta \pm 1.96\,\sigma`, with the sandwich covariance
:math:`(Z^\top\Phi)^{-1} S (\Phi^\top Z)^{-1}` (``Z = Φ`` for LS), where
:math:`S = \sum_{|l| \le L} (1 - |l|/(L+1))\, \Gamma_l`, :math:`\Gamma_l = \sum_k z_k \varepsilon_k
\varepsilon_{k-l} z_{k-l}^\top` (Newey & West 1987, Bartlett window): the residual of a filtered,
closed-loop regression is strongly autocorrelated, and the textbook
:math:`\sigma^2 (\Phi^\top\Phi)^{-1}` would be too narrow. :math:`L = 20 f_s/f_c` samples (20 correlation
lengths of the filter), computed with FFTs per trial (no N x N matrix). The uncorrected
standard deviations are kept in ``naive_std``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import scipy.optimize
import scipy.signal

from nnilc_opt.errors import ParameterError, SamplingTimeError, SignalError
from nnilc_opt.friction import NoFriction, StaticFriction
from nnilc_opt.plant import Actuator, Controller, Rig, Sensor

__all__ = ["LoopTrial", "LoopIdentification", "identify_loop", "FRICTION_KINDS", "default_cutoff_hz", "trials_to_log",
           "applied_command", "effective_command", "pid_gains",
           "rig_toml"]

FrictionKind = Literal["none", "offset", "coulomb", "static", "stribeck"]
FRICTION_KINDS: tuple[str, ...] = ("none", "offset", "coulomb", "static", "stribeck")
_FRICTION_PARAMS = {"none": (), "offset": ("offset",), "coulomb": ("Fc",), "static": ("Fc", "offset"),
                    "stribeck": ("Fc", "Fs", "offset")}
_BODY = ("M", "C", "Ks")
#: Samples at each end of a trial left out of the regression, in units of ``fs / fc``.
_BORDER_PER_CUTOFF = 3
#: Fewest regression samples per fitted parameter.
_MIN_ROWS_PER_PARAM = 50
#: Samples whose speed is below this fraction of the trial's peak speed are left out (sticking).
_LOW_SPEED = 0.02
#: Samples within this many ``fs / fc`` of a low-speed sample are left out too (the filter's reach).
_SPREAD_PER_CUTOFF = 2.0
#: Bartlett window of the autocorrelation-corrected covariance, in units of ``fs / fc``.
_LAGS_PER_CUTOFF = 20.0
#: Largest condition number of the column-normalized regressor accepted (a well-excited one is below 20).
_COND_MAX = 1e3
_VS_BOUNDS = (1e-5, 5e-2)
_Z95 = 1.959963984540054


def default_cutoff_hz(ts: float) -> float:
    """The automatic cut-off of the position filter, :math:`f_c = f_s/20` Hz (0.1 of Nyquist)."""
    return 1.0 / (20.0 * ts)


@dataclass(frozen=True, eq=False)
class LoopTrial:
    """One fixed-controller trial in the toolkit's units.

    Parameters
    ----------
    r : ndarray
        Reference, mm.
    y : ndarray
        Measured position, mm.
    v_applied : ndarray or None
        The applied (saturated) command, V; ``None`` when not logged.
    v_requested : ndarray or None
        The requested command (before saturation), V; used (clipped to the limits) when
        ``v_applied`` is not logged.
    u : ndarray or None
        Learned signal of the trial (mm serial, V parallel); zero when ``None``.
    name : str
        Label for messages.
    """

    r: np.ndarray
    y: np.ndarray
    v_applied: np.ndarray | None = None
    v_requested: np.ndarray | None = None
    u: np.ndarray | None = None
    name: str = "trial"

    def __post_init__(self) -> None:
        r = _signal(self.r, f"{self.name}.r")
        object.__setattr__(self, "r", r)
        for nm in ("y", "v_applied", "v_requested", "u"):
            v = getattr(self, nm)
            if v is None and nm != "y":
                continue
            object.__setattr__(self, nm, _signal(v, f"{self.name}.{nm}", r.size))

    @property
    def N(self) -> int:
        return int(self.r.size)


def _signal(x: Any, name: str, n: int | None = None) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise SignalError(f"{name}: expected a 1-D array, got shape {a.shape}")
    if n is not None and a.size != n:
        raise SignalError(f"{name}: expected {n} samples like r, got {a.size}")
    bad = ~np.isfinite(a)
    if bad.any():
        raise SignalError(f"{name}: contains NaN or inf at sample {int(np.argmax(bad))} (expected finite values)")
    return a


# ----------------------------------------------------------------------------------------------
# input normalisation
# ----------------------------------------------------------------------------------------------
def _trials_of(logs: Any, rig: Rig, notes: list[str] | None = None) -> list[LoopTrial]:
    """Every accepted form of ``logs`` as :class:`LoopTrial` (mm, V); checks ``ts`` against the rig.

    What a campaign log holds that the loop identification does not use (known inputs,
    disturbances, limits other than the rig's) is appended to ``notes``.
    """
    from nnilc_opt import io as _io
    from nnilc_opt.io.mapfile import unit_scale
    from nnilc_opt.signals import Trial

    if isinstance(logs, (LoopTrial, Trial, _io.CampaignLog, Mapping)) or (
            isinstance(logs, tuple) and logs and isinstance(logs[0], np.ndarray)):
        logs = [logs]
    if not isinstance(logs, Sequence) or isinstance(logs, (str, bytes)) or not logs:
        raise SignalError(f"logs: expected a CampaignLog, a Trial, (r, y, v_applied) arrays or a non-empty list of "
                          f"them, got {type(logs).__name__}")
    out: list[LoopTrial] = []
    for i, item in enumerate(logs):
        if isinstance(item, LoopTrial):
            out.append(item)
        elif isinstance(item, Trial):
            out.append(LoopTrial(item.r, item.y, item.v_applied, item.v, item.u, name=f"logs[{i}]"))
        elif isinstance(item, _io.CampaignLog):
            if abs(item.ts - rig.ts) > 1e-6 * rig.ts:
                raise SamplingTimeError(f"ts: the log {item.name or f'logs[{i}]'!r} has ts = {item.ts!r} s, the "
                                        f"rig (--config) has ts = {rig.ts!r} s; set [rig] ts to the log's")
            if item.architecture != rig.architecture:
                raise SignalError(f"architecture: the log {item.name or f'logs[{i}]'!r} is {item.architecture!r}, "
                                  f"the rig is {rig.architecture!r}")
            label = item.name or f"logs[{i}]"
            if notes is not None:
                for role in ("known_input", "disturbance"):
                    for c in item.channels_with_role(role):
                        notes.append(f"{label}: channel {c!r} (role {role!r}) is not used by the loop identification")
                lo, hi = item.command_limits
                if (lo, hi) != (rig.v_min, rig.v_max):
                    notes.append(f"{label}: command_limits [{lo:g}, {hi:g}] V differ from the rig's "
                                 f"[{rig.v_min:g}, {rig.v_max:g}] V (the rig's are used to reconstruct commands and "
                                 "in the IV simulation)")
            sc = unit_scale(item.position_unit, "mm")
            usc = sc if item.architecture == "serial" else 1.0
            for tr in item.complete_trials():
                ch = tr.channels
                req = ch.get("requested_command")
                out.append(LoopTrial(ch["reference"] * sc, ch["measured_output"] * sc, ch["command"],
                                     None if req is None else req, ch["learned_signal"] * usc,
                                     name=f"{item.name or f'logs[{i}]'} trial {tr.index}"))
            if not item.complete_trials():
                raise SignalError(f"logs[{i}]: the campaign {item.name!r} has no complete trial")
        elif isinstance(item, Mapping):
            extra = set(item) - {"r", "y", "v_applied", "v_requested", "u"}
            if extra or "r" not in item or "y" not in item:
                raise SignalError(f"logs[{i}]: expected keys r, y and optionally v_applied, v_requested, u; got "
                                  f"{sorted(item)}")
            out.append(LoopTrial(name=f"logs[{i}]", **item))
        elif isinstance(item, tuple) and 2 <= len(item) <= 3:
            out.append(LoopTrial(item[0], item[1], item[2] if len(item) == 3 else None, name=f"logs[{i}]"))
        else:
            raise SignalError(f"logs[{i}]: expected a CampaignLog, a Trial, a LoopTrial, a dict or (r, y[, "
                              f"v_applied]), got {type(item).__name__}")
    return out


def applied_command(trial: LoopTrial, rig: Rig) -> tuple[np.ndarray, str]:
    """The applied command of a trial and where it came from.

    The logged ``v_applied``; else the logged requested command clipped to ``[v_min, v_max]``;
    else the command the rig's controller requests for the logged ``r`` and ``y``
    (:meth:`~nnilc_opt.plant.Controller.requested_command`, the learned signal added where the
    architecture adds it), clipped.
    """
    if trial.v_applied is not None:
        return trial.v_applied, "logged"
    if trial.v_requested is not None:
        return np.clip(trial.v_requested, rig.v_min, rig.v_max), "requested, clipped"
    u = np.zeros(trial.N) if trial.u is None else trial.u
    rc = trial.r + u if rig.architecture == "serial" else trial.r
    add = u if rig.architecture == "parallel" else None
    v = rig.controller.requested_command(rc, trial.y, rig.v_min, rig.v_max, add)
    return np.clip(v, rig.v_min, rig.v_max), "reconstructed from r and y"


def effective_command(v: np.ndarray, rig: Rig) -> np.ndarray:
    """:math:`v_{\\mathrm{eff}} = S(z) z^{-d} v` from rest: what the actuator receives."""
    d = int(rig.delay_samples)
    if d:
        v = np.concatenate([np.zeros(d), v[:-d]])
    if rig.series is not None:
        num, den = (np.asarray(x, float) for x in rig.series)
        num = np.r_[np.zeros(den.size - num.size), num]  # descending powers of z: pad to z^-1 form
        v = scipy.signal.lfilter(num, den, v)
    return v


# ----------------------------------------------------------------------------------------------
# regressor
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Prepared:
    """One trial's filtered signals at the interval midpoints (SI), and its row mask."""

    acc: np.ndarray
    vel: np.ndarray
    pos: np.ndarray
    force_cols: dict           # name -> H(column) of the known input side (gain * v_eff)
    sgn: np.ndarray            # sign(vel)
    mask: np.ndarray


def _butter(fc: float, ts: float):
    wn = 2.0 * fc * ts
    if not 0.0 < wn < 1.0:
        raise ParameterError(f"cutoff_hz: expected below the Nyquist frequency {0.5 / ts:g} Hz, got {fc!r}")
    return scipy.signal.butter(4, wn)


def _kinematics(q_m: np.ndarray, ts: float, ba) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Filtered position, mid-interval velocity and acceleration (length N-1; NaN where undefined)."""
    b, a = ba
    qf = scipy.signal.filtfilt(b, a, q_m)
    d1 = np.diff(qf) / ts                       # mean velocity on [t_k, t_k+1]
    pos = 0.5 * (qf[:-1] + qf[1:])
    # node velocity from the interval means, 4th order: x'(t_k) = (-d1[k-2] + 7 d1[k-1] + 7 d1[k] - d1[k+1]) / 12
    vn = np.full(qf.size, np.nan)
    vn[2:-2] = (-d1[:-3] + 7.0 * d1[1:-2] + 7.0 * d1[2:-1] - d1[3:]) / 12.0
    acc = np.diff(vn) / ts                        # interval mean of x'': (x'(t_k+1) - x'(t_k)) / ts
    return pos, d1, acc


def _lp(x: np.ndarray, ba) -> np.ndarray:
    return scipy.signal.filtfilt(ba[0], ba[1], x)


def _columns(p: _Prepared, names: Sequence[str], vs: float | None, ba) -> np.ndarray:
    cols = []
    for n in names:
        if n == "M":
            cols.append(p.acc)
        elif n == "C":
            cols.append(p.vel)
        elif n == "Ks":
            cols.append(p.pos)
        elif n == "Fc":
            cols.append(p.force_cols["sgn"])
        elif n == "offset":
            cols.append(np.ones_like(p.vel))
        elif n == "Fs":
            assert vs is not None
            cols.append(_lp(p.sgn * np.exp(-(p.vel / vs) ** 2), ba))
        elif n == "gain":
            cols.append(-p.force_cols["veff"])
        else:  # pragma: no cover
            raise AssertionError(n)
    return np.column_stack(cols)[p.mask]


def _prepare(q_mm: np.ndarray, veff: np.ndarray, ts: float, ba, border: int, low_speed: bool,
             mask: np.ndarray | None = None, spread: int = 0) -> _Prepared:
    pos, vel, acc = _kinematics(q_mm * 1e-3, ts, ba)
    sgn = np.sign(vel)
    fcols = {"sgn": _lp(sgn, ba), "veff": _lp(veff[:-1], ba)}
    if mask is None:
        n = vel.size
        mask = np.zeros(n, bool)
        if n > 2 * border + 2:
            mask[border:n - border] = True
        mask &= np.isfinite(acc)
        if low_speed:
            vmax = float(np.max(np.abs(vel[mask]))) if mask.any() else 0.0
            slow = (np.abs(vel) <= _LOW_SPEED * vmax).astype(float)
            # the filter spreads a reversal (and its sticking) over about 2/fc: leave that out too
            slow = np.convolve(slow, np.ones(2 * spread + 1), mode="same") > 0.5
            mask &= ~slow
    acc = np.where(np.isfinite(acc), acc, 0.0)
    return _Prepared(acc=acc, vel=vel, pos=pos, force_cols=fcols, sgn=sgn, mask=mask)


# ----------------------------------------------------------------------------------------------
# result
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class LoopIdentification:
    """The identified loop model (SI units: kg, N·s/m, N/m, N/V, N, m/s).

    Attributes
    ----------
    params : dict
        Every parameter of the model: ``M, C, Ks, gain`` and the friction's (``Fc, Fs, vs,
        offset``); fitted and fixed ones.
    fitted : tuple of str
        The names estimated from the data (the others are the base rig's).
    ci95 : dict
        name -> (lo, hi), 95 % confidence interval of each fitted parameter (``vs``: none).
    std, naive_std : dict
        Standard deviation of each fitted parameter: autocorrelation-corrected (used for the
        intervals) and the textbook :math:`\\sigma^2(\\Phi^\\top\\Phi)^{-1}` one.
    rel_std : dict
        ``std / |value|``.
    ls_params : dict
        The IDIM-LS estimate (before the IV iterations).
    friction : str
        The friction model (:data:`FRICTION_KINDS`).
    rig : Rig
        The base rig with the identified actuator and friction.
    base : Rig
        The base rig.
    frf : FrequencyResponse or None
        The non-parametric frequency response of the periodic trials (:mod:`.frf`), with the
        identified model on the same lines.
    method : str
        ``"IDIM-IV"`` or ``"IDIM-LS"`` (when the IV step could not run).
    iv_iterations : int
    condition_number : float
        Of the column-normalized regressor.
    residual_rel : float
        :math:`\\|y - \\Phi\\hat\\theta\\| / \\|y\\|`.
    rows : int
        Samples used.
    cutoff_hz : float
    command_source : tuple of str
        Per trial: ``"logged"``, ``"requested, clipped"`` or ``"reconstructed from r and y"``.
    warnings : tuple of str
    elapsed_s : float
    """

    params: Mapping[str, float]
    fitted: tuple[str, ...]
    ci95: Mapping[str, tuple[float, float]]
    std: Mapping[str, float]
    naive_std: Mapping[str, float]
    rel_std: Mapping[str, float]
    ls_params: Mapping[str, float]
    friction: str
    rig: Rig
    base: Rig
    frf: Any = None
    method: str = "IDIM-IV"
    iv_iterations: int = 0
    condition_number: float = math.nan
    residual_rel: float = math.nan
    rows: int = 0
    cutoff_hz: float = math.nan
    command_source: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    elapsed_s: float = 0.0

    def __post_init__(self) -> None:
        if self.friction not in FRICTION_KINDS:
            raise ParameterError(f"friction: expected one of {list(FRICTION_KINDS)}, got {self.friction!r}")
        for n in self.fitted:
            if n not in self.params:
                raise ParameterError(f"fitted: {n!r} is not a parameter ({sorted(self.params)})")
        object.__setattr__(self, "params", dict(self.params))
        object.__setattr__(self, "ci95", {k: (float(a), float(b)) for k, (a, b) in self.ci95.items()})

    def rig_toml(self) -> str:
        """The ready-to-paste ``[rig]`` table of the identified model (:func:`rig_toml`)."""
        return rig_toml(self.rig, identified=self)

    def to_json_dict(self) -> dict[str, Any]:
        """Plain JSON-serialisable dict."""
        d: dict[str, Any] = {
            "method": self.method, "friction": self.friction, "params": dict(self.params),
            "fitted": list(self.fitted), "ci95": {k: list(v) for k, v in self.ci95.items()},
            "std": dict(self.std), "naive_std": dict(self.naive_std), "rel_std": dict(self.rel_std),
            "ls_params": dict(self.ls_params), "iv_iterations": self.iv_iterations,
            "condition_number": self.condition_number, "residual_rel": self.residual_rel, "rows": self.rows,
            "cutoff_hz": self.cutoff_hz, "ts": self.rig.ts, "command_source": list(self.command_source),
            "warnings": list(self.warnings), "elapsed_s": self.elapsed_s, "rig_toml": self.rig_toml(),
        }
        if self.frf is not None:
            d["frf"] = self.frf.to_json_dict()
        return d

    def summary(self) -> str:
        """A text summary: the parameters with their intervals, the fit, the FRF, the warnings."""
        units = {"M": "kg", "C": "N s/m", "Ks": "N/m", "gain": "N/V", "Fc": "N", "Fs": "N", "vs": "m/s",
                 "offset": "N"}
        lines = [f"{self.method} ({self.iv_iterations} IV iterations), friction {self.friction!r}, "
                 f"{self.rows} samples, filter cut-off {self.cutoff_hz:.4g} Hz, cond {self.condition_number:.3g}, "
                 f"residual {100 * self.residual_rel:.3g} %"]
        for k, v in self.params.items():
            if k in self.ci95:
                lo, hi = self.ci95[k]
                lines.append(f"  {k:<6} = {v:.6g} {units.get(k, '')}   95 % CI [{lo:.6g}, {hi:.6g}]  "
                             f"(rel. std {100 * self.rel_std[k]:.3g} %)")
            elif k in self.fitted:
                lines.append(f"  {k:<6} = {v:.6g} {units.get(k, '')}   (1-D search)")
            else:
                lines.append(f"  {k:<6} = {v:.6g} {units.get(k, '')}   (fixed: base rig)")
        if self.frf is not None:
            lines.append(self.frf.summary())
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# covariance
# ----------------------------------------------------------------------------------------------
def _hac(scores: list[np.ndarray], lags: int) -> np.ndarray:
    """:math:`S = \\sum_{|l|\\le L} (1 - |l|/(L+1)) \\sum_k g_k g_{k-l}^\\top` per trial, by FFT."""
    p = scores[0].shape[1]
    S = np.zeros((p, p))
    for g in scores:
        n = g.shape[0]
        L = min(lags, n - 1)
        nfft = 1 << int(math.ceil(math.log2(2 * n)))
        Fg = np.fft.rfft(g, nfft, axis=0)
        w = np.zeros(nfft)
        w[0] = 1.0
        l = np.arange(1, L + 1)
        w[l] = 1.0 - l / (L + 1.0)
        w[nfft - l] = w[l]
        # cross-correlation c_ij[l] = sum_k g_i[k+l] g_j[k]; S_ij = sum_l w_l c_ij[l]
        for i in range(p):
            c = np.fft.irfft(Fg[:, [i]] * np.conj(Fg), nfft, axis=0)
            S[i] += w @ c
    return 0.5 * (S + S.T)


# ----------------------------------------------------------------------------------------------
# the identification
# ----------------------------------------------------------------------------------------------
def _friction_model(kind: str, p: Mapping[str, float], v_eps: float):
    if kind == "none":
        return NoFriction()
    Fc = max(p.get("Fc", 0.0), 0.0)
    Fs = max(p.get("Fs", Fc), Fc)
    return StaticFriction(Fc=Fc, Fs=Fs, vs=p.get("vs", 1e-3), Fv=0.0, v_eps=v_eps, offset=p.get("offset", 0.0))


def _model_rig(base: Rig, kind: str, p: Mapping[str, float], v_eps: float) -> Rig:
    act = Actuator(M=p["M"], C=max(p["C"], 0.0), Ks=max(p["Ks"], 0.0), gain=p["gain"])
    return base.with_(actuator=act, friction=_friction_model(kind, p, v_eps))


def identify_loop(
    logs: Any,
    rig: Rig,
    *,
    friction: FrictionKind = "static",
    fit: Sequence[str] = ("M", "C", "Ks"),
    gain_known: bool = True,
    cutoff_hz: float | None = None,
    iv_iterations: int = 3,
    frf: bool = True,
    period: int | None = None,
) -> LoopIdentification:
    r"""Identify the rigid body and friction of a position loop from fixed-controller trials.

    Parameters
    ----------
    logs : CampaignLog, Trial, LoopTrial, dict, tuple or a list of them
        The trials: campaign logs as :mod:`nnilc_opt.io` loads them (complete trials;
        ``command`` is the applied command, ``requested_command`` an optional extra channel),
        simulator :class:`~nnilc_opt.signals.Trial` records, or arrays ``(r, y[, v_applied])``
        / ``{"r", "y", "v_applied", "v_requested", "u"}`` in mm and V. Without ``v_applied`` the
        command is the requested one clipped to the limits, or, without that either, the one the
        rig's controller requests for ``r`` and ``y`` (:func:`applied_command`).
    rig : Rig
        The base model (the user's configuration): ``ts``, the controller, the limits, the
        series dynamics and delay, the gain (and ``M`` when ``gain_known=False``), the
        architecture; its ``C``/``Ks`` are used for the body parameters not in ``fit``.
    friction : {"none", "offset", "coulomb", "static", "stribeck"}
        The friction model (module docstring).
    fit : sequence of {"M", "C", "Ks"}
        The body parameters to estimate; the others are the base rig's.
    gain_known : bool
        ``True``: the gain is the base rig's (gain and mass are not separately identifiable
        from position data). ``False``: fit the gain with ``M`` fixed to the base rig's.
    cutoff_hz : float, optional
        Cut-off of the zero-phase position filter; default :func:`default_cutoff_hz` (fs/20).
    iv_iterations : int
        IDIM-IV iterations after IDIM-LS (0: LS only).
    frf : bool
        Estimate the non-parametric frequency response from the periodic trials
        (:func:`~nnilc_opt.rig.identify.frf.loop_frf`).
    period : int, optional
        The reference period in samples for the FRF (detected when omitted).

    Returns
    -------
    LoopIdentification

    Raises
    ------
    SamplingTimeError
        A log's ``ts`` differs from the rig's.
    SignalError
        NaN in a signal, logs too short, no excitation (the velocity never changes sign with
        a Coulomb term; a rank-deficient regressor: the message names the parameter and the
        condition number).
    ParameterError
        Bad ``friction``, ``fit``, ``cutoff_hz``, ``iv_iterations``.

    Notes
    -----
    The inverse model, IDIM (Gautier, Janot, Vandanjon 2013, eqs. (1)-(4)):

    .. math::

        H\{g\, v_{\mathrm{eff}}\}_{k+1/2} = M \hat{\ddot x}_{k+1/2} + C \hat{\dot x}_{k+1/2}
            + K_s \hat x_{k+1/2} + F_c H\{\operatorname{sign}\hat{\dot x}\}_{k+1/2} + F_0 + \varepsilon_k,

    LS: :math:`\hat\theta = (\Phi^\top\Phi)^{-1}\Phi^\top y`; IV (their eq. (19)):
    :math:`\hat\theta = (Z^\top\Phi)^{-1}Z^\top y` with :math:`Z = \Phi(\hat x^{sim}(\hat\theta_{prev}))`.
    """
    t0 = time.perf_counter()
    if not isinstance(rig, Rig):
        raise ParameterError(f"rig: expected a Rig, got {type(rig).__name__}")
    if friction not in FRICTION_KINDS:
        raise ParameterError(f"friction: expected one of {list(FRICTION_KINDS)}, got {friction!r}")
    if isinstance(fit, str):
        fit = (fit,)
    fit = tuple(fit)
    bad = [f for f in fit if f not in _BODY]
    if bad or len(set(fit)) != len(fit):
        raise ParameterError(f"fit: expected distinct names among {list(_BODY)}, got {list(fit)}")
    if not isinstance(gain_known, bool):
        raise ParameterError(f"gain_known: expected True or False, got {gain_known!r}")
    if isinstance(iv_iterations, bool) or not isinstance(iv_iterations, int) or not 0 <= iv_iterations <= 20:
        raise ParameterError(f"iv_iterations: expected an integer in [0, 20], got {iv_iterations!r}")
    warnings: list[str] = []
    if not gain_known and "M" in fit:
        fit = tuple(f for f in fit if f != "M")
        warnings.append("gain_known=False: M is fixed to the base rig's value (M and gain are not separately "
                        "identifiable from position data)")
    fc = default_cutoff_hz(rig.ts) if cutoff_hz is None else float(cutoff_hz)
    ba = _butter(fc, rig.ts)
    border = int(math.ceil(_BORDER_PER_CUTOFF / (fc * rig.ts)))
    lags = int(math.ceil(_LAGS_PER_CUTOFF / (fc * rig.ts)))
    spread = int(math.ceil(_SPREAD_PER_CUTOFF / (fc * rig.ts)))

    trials = _trials_of(logs, rig, warnings)
    names = list(fit) + ([] if gain_known else ["gain"]) + list(_FRICTION_PARAMS[friction])
    fixed = {"M": rig.actuator.M, "C": rig.actuator.C, "Ks": rig.actuator.Ks, "gain": rig.actuator.gain}
    known = [n for n in ("M", "C", "Ks") if n not in names]
    coulomb = "Fc" in names
    v_eps = rig.friction.v_eps if isinstance(rig.friction, StaticFriction) else 1e-4

    cmds, sources = [], []
    for tr in trials:
        v, src = applied_command(tr, rig)
        cmds.append(v)
        sources.append(src)
    preps: list[_Prepared] = []
    for tr, v in zip(trials, cmds):
        if tr.N < 2 * border + _MIN_ROWS_PER_PARAM * len(names):
            raise SignalError(f"{tr.name}: {tr.N} samples is too short: need at least "
                              f"{2 * border + _MIN_ROWS_PER_PARAM * len(names)} ({border} filter-edge samples at each "
                              f"end at the cut-off {fc:g} Hz, {_MIN_ROWS_PER_PARAM} per parameter)")
        preps.append(_prepare(tr.y, effective_command(v, rig), rig.ts, ba, border, coulomb, spread=spread))
    rows = sum(int(p.mask.sum()) for p in preps)
    if rows < _MIN_ROWS_PER_PARAM * len(names):
        raise SignalError(f"logs: {rows} usable samples (moving, away from the filter edges), need "
                          f"{_MIN_ROWS_PER_PARAM * len(names)} for {len(names)} parameters: the trials are too short "
                          "or barely move")
    if coulomb or "offset" in names:
        s = np.concatenate([p.sgn[p.mask] for p in preps])
        if coulomb and (np.all(s >= 0) or np.all(s <= 0)):
            raise SignalError("logs: no excitation of the Coulomb friction: the velocity never changes sign "
                              "(move in both directions, e.g. a sine or multisine reference)")

    def lhs(p: _Prepared, g: float) -> np.ndarray:
        y = g * p.force_cols["veff"] if gain_known else np.zeros_like(p.vel)
        out = y[p.mask]
        for n in known:
            out = out - fixed[n] * _columns(p, [n], None, ba)[:, 0]
        return out

    def regress(prs: list[_Prepared], vs: float | None, inst: list[_Prepared] | None = None):
        X = np.vstack([_columns(p, names, vs, ba) for p in prs])
        y = np.concatenate([lhs(p, fixed["gain"]) for p in prs])
        Z = X if inst is None else np.vstack([_columns(q, names, vs, ba) for q in inst])
        return X, y, Z

    def solve(X, y, Z):
        scale = np.sqrt(np.sum(X * X, axis=0))
        scale[scale == 0] = 1.0
        A = Z.T @ X
        theta = np.linalg.solve(A / scale, Z.T @ y)
        return theta / scale

    def check_rank(X):
        scale = np.sqrt(np.sum(X * X, axis=0))
        zero = [names[j] for j in range(X.shape[1]) if scale[j] == 0]
        if zero:
            raise SignalError(f"logs: no excitation of {zero}: the regressor column is zero")
        Xn = X / scale
        sv = np.linalg.svd(Xn, compute_uv=False)
        cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
        if not cond < _COND_MAX:
            _, _, Vt = np.linalg.svd(Xn, full_matrices=False)
            worst = names[int(np.argmax(np.abs(Vt[-1])))]
            raise SignalError(f"logs: the regressor is rank deficient (condition number {cond:.3g} > {_COND_MAX:g}): "
                              f"the trials do not excite {worst!r} independently of the other parameters "
                              f"{[n for n in names if n != worst]}; use references with more amplitudes and frequencies")
        return cond

    vs: float | None = None
    if friction == "stribeck":
        def cost(logv: float) -> float:
            X, y, Z = regress(preps, math.exp(logv))
            th = solve(X, y, Z)
            return float(np.sum((y - X @ th) ** 2))

        grid = np.linspace(math.log(_VS_BOUNDS[0]), math.log(_VS_BOUNDS[1]), 15)
        costs = [cost(g) for g in grid]
        i = int(np.argmin(costs))
        res = scipy.optimize.minimize_scalar(cost, bounds=(grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]),
                                             method="bounded", options={"xatol": 1e-3})
        vs = math.exp(float(res.x))
    X, y, Z = regress(preps, vs)
    cond = check_rank(X)
    theta = solve(X, y, Z)

    # the Stribeck column's coefficient is Fs - Fc: T maps the regression's theta to the parameters
    T = np.eye(len(names))
    if friction == "stribeck":
        T[names.index("Fs"), names.index("Fc")] = 1.0

    def as_params(th) -> dict[str, float]:
        p = dict(fixed)
        p.update({n: float(v) for n, v in zip(names, T @ th)})
        if friction == "stribeck":
            p["vs"] = float(vs)
        return p

    ls = as_params(theta)
    method, done = "IDIM-LS", 0
    inst = None
    from nnilc_opt.sim import simulate_trial

    quiet = Sensor(noise_std_mm=0.0, bits=0)
    for it in range(iv_iterations):
        p = as_params(theta)
        if p["M"] <= 0 or p["gain"] <= 0:
            warnings.append(f"IDIM-IV skipped: the LS estimate has M = {p['M']:.4g}, gain = {p['gain']:.4g}")
            break
        try:
            mrig = _model_rig(rig, friction, p, v_eps).with_(sensor=quiet)
            if np.max(np.abs(mrig.closed_loop().poles())) >= 1.0:
                warnings.append("IDIM-IV skipped: the identified model is unstable in closed loop")
                break
            built = []
            for tr, pr in zip(trials, preps):
                sim = simulate_trial(mrig, tr.r, tr.u, seed=None)
                if not np.all(np.isfinite(sim.y_true)):
                    raise SignalError("the simulated model diverged")
                built.append(_prepare(sim.y_true, effective_command(sim.v_applied, rig), rig.ts, ba, border, coulomb,
                                     mask=pr.mask))
        except (ParameterError, SignalError) as exc:
            warnings.append(f"IDIM-IV stopped after {it} iterations: {exc}")
            break
        inst = built
        X, y, Z = regress(preps, vs, inst)
        new = solve(X, y, Z)
        done, method = it + 1, "IDIM-IV"
        change = float(np.max(np.abs(new - theta) / np.maximum(np.abs(new), 1e-12)))
        theta = new
        if change < 1e-4:
            break
    if inst is None:
        X, y, Z = regress(preps, vs)
    resid = y - X @ theta
    # scores per trial (masked samples contribute zero), for the autocorrelation-corrected covariance
    scores, k = [], 0
    for p in preps:
        m = p.mask
        g = np.zeros((m.size, len(names)))
        n = int(m.sum())
        g[m] = Z[k:k + n] * resid[k:k + n, None]
        k += n
        scores.append(g)
    A_inv = np.linalg.inv(Z.T @ X)
    cov = T @ A_inv @ _hac(scores, lags) @ A_inv.T @ T.T
    sigma2 = float(resid @ resid) / max(resid.size - len(names), 1)
    naive = sigma2 * T @ A_inv @ (Z.T @ Z) @ A_inv.T @ T.T
    params = as_params(theta)
    std = {n: float(math.sqrt(max(cov[j, j], 0.0))) for j, n in enumerate(names)}
    nstd = {n: float(math.sqrt(max(naive[j, j], 0.0))) for j, n in enumerate(names)}
    ci = {n: (params[n] - _Z95 * std[n], params[n] + _Z95 * std[n]) for n in names}
    rel = {n: std[n] / abs(params[n]) if params[n] != 0 else math.inf for n in names}
    for n in ("M", "gain"):
        if params[n] <= 0:
            raise SignalError(f"logs: the identified {n} is {params[n]:.4g} (not positive): the trials do not excite "
                              "the inertia (use faster references)")
    for n in ("C", "Ks", "Fc"):
        if n in names and params[n] < 0:
            warnings.append(f"identified {n} = {params[n]:.4g} < 0 (not significant if its interval contains 0); "
                            "the model rig uses 0")
    if friction == "stribeck" and params["Fs"] < params["Fc"]:
        warnings.append(f"identified Fs = {params['Fs']:.4g} < Fc = {params['Fc']:.4g}; the model rig uses Fs = Fc")
    model = _model_rig(rig, friction, params, v_eps)
    result = LoopIdentification(
        params=params, fitted=tuple(names) + (("vs",) if friction == "stribeck" else ()), ci95=ci, std=std,
        naive_std=nstd, rel_std=rel, ls_params=ls, friction=friction, rig=model, base=rig, method=method,
        iv_iterations=done, condition_number=cond, residual_rel=float(np.linalg.norm(resid) / np.linalg.norm(y)),
        rows=rows, cutoff_hz=fc, command_source=tuple(sources), warnings=tuple(warnings))
    if frf:
        from .frf import loop_frf

        fr = loop_frf(trials, cmds, rig.ts, model=model.plant(), period=period)
        if fr is not None:
            result = replace(result, frf=fr)
    return replace(result, elapsed_s=time.perf_counter() - t0)


# ----------------------------------------------------------------------------------------------
# the [rig] table
# ----------------------------------------------------------------------------------------------
def _num(x: float) -> str:
    """A TOML float with 12 significant digits (the identified values carry far fewer)."""
    x = float(f"{float(x):.12g}")
    return repr(x)


def _arr(xs) -> str:
    return "[" + ", ".join(_num(x) for x in np.ravel(xs)) + "]"


def pid_gains(controller: Controller) -> dict[str, float] | None:
    """``{kp, ki, kd, tf}`` of a 1-DOF controller that is the contract's discrete PI/PID, else ``None``.

    The contract's PID (``[rig.controller] type = "pid"``): integrator forward Euler
    :math:`k_i t_s/(z-1)`, derivative backward Euler :math:`k_d (z-1)/((t_f+t_s) z - t_f)`, so
    :math:`C(z) = k_p + k_i t_s/(z-1) + k_d (z-1)/((t_f+t_s)z - t_f)`. Recovered from the
    partial fractions of the controller's transfer function and checked on its frequency response.
    """
    c = controller.ss()
    Br, By = c.B[:, 0], c.B[:, 1]
    Dr, Dy = c.D[0, 0], c.D[0, 1]
    scale = max(1.0, float(np.max(np.abs(c.B))) if c.B.size else 1.0, abs(Dr))
    if np.max(np.abs(Br + By), initial=0.0) > 1e-12 * scale or abs(Dr + Dy) > 1e-12 * scale:
        return None
    ts = controller.ts
    n = c.A.shape[0]
    if n not in (1, 2):
        return None
    # the integrator must be a state of its own (a parallel PID): the anti-windup holds that state,
    # so a PI followed by a lead (same transfer function) is not rewritten as a PID
    units = [i for i in range(n) if c.A[i, i] == 1.0 and not np.any(np.delete(c.A[i], i))
             and not np.any(np.delete(c.A[:, i], i))]
    if controller.integrator is not None:
        units = [i for i in units if i == controller.integrator]
    if len(units) != 1:
        return None
    num, den = scipy.signal.ss2tf(c.A, c.B[:, :1], c.C, c.D[:, :1])
    num = np.ravel(num)
    try:
        res, poles, direct = scipy.signal.residue(num, den)
    except Exception:  # pragma: no cover - numerical failure: not a PID
        return None
    poles = np.real_if_close(poles, tol=1e6)
    if np.iscomplexobj(poles):
        return None
    i1 = [j for j, p in enumerate(poles) if abs(p - 1.0) < 1e-9]
    if len(i1) != 1:
        return None
    ki = float(np.real(res[i1[0]])) / ts
    d0 = float(np.real(direct[0])) if np.size(direct) else 0.0
    kp, kd, tf = d0, 0.0, 0.0
    if n == 2:
        j = 1 - i1[0]
        a = float(np.real(poles[j]))
        if not 0.0 <= a < 1.0:
            return None
        g = float(np.real(res[j])) / (a - 1.0)
        kp = d0 - g
        tf = a * ts / (1.0 - a)
        kd = g * (tf + ts)
    f = np.logspace(-2, math.log10(0.45 / ts), 50)
    z = np.exp(2j * np.pi * f * ts)
    C_pid = kp + ki * ts / (z - 1.0) + kd * (z - 1.0) / ((tf + ts) * z - tf)
    from nnilc_opt.plant import DiscreteSS

    C_ss = DiscreteSS(c.A, c.B[:, :1], c.C, c.D[:, :1], ts).freqresp(f)
    if np.max(np.abs(C_pid - C_ss) / np.maximum(np.abs(C_ss), 1e-300)) > 1e-6:
        return None
    return {"kp": kp, "ki": ki, "kd": kd, "tf": tf}


def rig_toml(rig: Rig, identified: LoopIdentification | None = None) -> str:
    """A ``[rig]`` table in the contract's keys (issue 28) describing ``rig``.

    ``ts``; ``[rig.controller]`` as ``type = "pid"`` when the controller is the contract's
    discrete PI/PID (:func:`pid_gains`), else ``type = "ss"`` matrices on the error in mm for a
    one-degree-of-freedom controller, else ``type = "preset"`` (a two-degree-of-freedom
    controller such as the EMPS cascade is the preset's); ``[rig.plant] type = "rigid-body"``
    with ``M, C, Ks, gain``; ``[rig.series]`` in ``z`` when the rig has one; ``friction`` and
    ``friction_params``; the limits, the delay and the architecture.
    """
    a = rig.actuator
    fr = rig.friction
    L = ["# the rig of nnilc-opt (issue-28 [rig] keys)"] if identified is None else [
        f"# identified by nnilc-opt identify ({identified.method}, friction {identified.friction!r}); paste into "
        "the configuration"]
    if identified is not None:
        ci = ", ".join(f"{k} [{lo:.6g}, {hi:.6g}]" for k, (lo, hi) in identified.ci95.items())
        L.append(f"# 95 % confidence intervals: {ci}")
    from nnilc_opt.friction import LuGreFriction

    fkind = "none" if isinstance(fr, NoFriction) else "static" if isinstance(fr, StaticFriction) else "default"
    L += ["[rig]", f"ts = {_num(rig.ts)}", f'friction = "{fkind}"']
    L += [f"v_min = {_num(rig.v_min)}", f"v_max = {_num(rig.v_max)}", f'architecture = "{rig.architecture}"']
    if rig.delay_samples:
        L.append(f"delay_samples = {int(rig.delay_samples)}")
    if isinstance(fr, (StaticFriction, LuGreFriction)):   # LuGre: the calibrated preset's model, its parameters
        keys = [k for k in fr.__dict__ if k != "kind"]
        L.append("friction_params = { " + ", ".join(f"{k} = {_num(getattr(fr, k))}" for k in keys) + " }")
    L += ["", "[rig.controller]"]
    c = rig.controller
    gains = pid_gains(c)
    aw = '"conditional"' if c.integrator is not None else '"none"'
    if gains is not None:
        kind = "pid" if gains["kd"] != 0.0 else "pi"
        L.append(f'type = "{kind}"')
        L += [f"kp = {_num(gains['kp'])}", f"ki = {_num(gains['ki'])}"]
        if kind == "pid":
            L += [f"kd = {_num(gains['kd'])}", f"tf = {_num(gains['tf'])}"]
        L += [f"anti_windup = {aw}", 'error_unit = "mm"']
    else:
        s = c.ss()
        one_dof = np.allclose(s.B[:, 0], -s.B[:, 1], rtol=0, atol=1e-12) and abs(s.D[0, 0] + s.D[0, 1]) <= 1e-12
        if one_dof:
            L.append('type = "ss"')
            L.append("A = [" + ", ".join(_arr(row) for row in s.A) + "]")
            L += [f"B = {_arr(s.B[:, 0])}", f"C = {_arr(s.C[0])}", f"D = {_num(s.D[0, 0])}"]
            if c.integrator is not None:
                L.append(f"integrator = {int(c.integrator)}")
            L.append(f"anti_windup = {aw}")
        else:
            from nnilc_opt.plant import RIG_PRESETS

            L.append('type = "preset"   # a two-degree-of-freedom controller (e.g. the EMPS cascade): the preset\'s')
            if rig.name in RIG_PRESETS:   # the preset is a key of [rig], before its sub-tables
                L.insert(L.index("[rig]") + 1, f'preset = "{rig.name}"')
                if RIG_PRESETS[rig.name]().controller != c:
                    L.append(f"# NOTE: this controller differs from the {rig.name!r} preset's: {c.description or c.name}")
            else:
                L.append("# NOTE: no configuration key describes this two-degree-of-freedom controller")
    L += ["", "[rig.plant]", 'type = "rigid-body"',
          f"M = {_num(a.M)}", f"C = {_num(a.C)}", f"Ks = {_num(a.Ks)}", f"gain = {_num(a.gain)}"]
    if rig.series is not None:
        num, den = rig.series
        L += ["", "[rig.series]", f"num = {_arr(num)}", f"den = {_arr(den)}", 'domain = "z"']
    return "\n".join(L) + "\n"


def trials_to_log(trials: Sequence[Any], rig: Rig, reference_ids: Sequence[str] | None = None,
                  name: str = "identification") -> Any:
    """Simulated :class:`~nnilc_opt.signals.Trial` records as a campaign log (positions in mm).

    One trial per record, ``reference_id`` from ``reference_ids`` (default ``"r0"``, ``"r1"``, ...), written by
    :func:`nnilc_opt.rig.next_trial.campaign_to_log` (``command`` the applied command, ``requested_command`` the
    requested one). For tests and examples that go through the log path (``nnilc-opt identify LOG --config BASE``).
    """
    from nnilc_opt.signals import Campaign, TrialRecord

    from ..next_trial import campaign_to_log

    ids = [f"r{i}" for i in range(len(trials))] if reference_ids is None else list(reference_ids)
    if len(ids) != len(trials):
        raise SignalError(f"reference_ids: expected {len(trials)} labels, got {len(ids)}")
    recs = tuple(TrialRecord(j=j, trial=tr, y_filtered=tr.y, u_next=tr.u, reference_label=str(rid),
                             status="simulated", update_time_s=0.0) for j, (tr, rid) in enumerate(zip(trials, ids)))
    return campaign_to_log(Campaign(law=name, records=recs), rig, name=name)
