"""The tables of a run configuration, the size limits, and the law registry :data:`LAWS`.

One :class:`~nnilc_opt.config.schema.Table` per TOML table (``docs/config.md`` is generated from
them): :data:`TOP`, :data:`RIG` (with :data:`ACTUATOR`, :data:`SENSOR`, :data:`SERIES`),
:data:`TASK` (with :data:`SEGMENT`), :data:`FILTER`, one table per law in :data:`LAWS`, the Q-filter
tables :data:`Q_TABLES`, :data:`VARIANT`, :data:`SEEDING` and :data:`STABILITY` (with
:data:`UNCERTAINTY`). The meanings and defaults are the text of the docs; the ranges are the ones
the parser enforces (the builders of :mod:`nnilc_opt.config.build` and
:mod:`nnilc_opt.config.parse` read them from here).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..friction import FRICTION_PRESETS
from ..laws import ConstrainedNormOptimalILC, GradientILC, NormOptimalILC, PDTypeILC, PlantInversionILC
from ..loop import FILTER_MODELS
from ..plant import RIG_PRESETS
from ..qp import BACKENDS
from .schema import Key, Table

__all__ = ["MEMORY_BUDGET_BYTES", "TRIAL_CHANNELS", "LAWS", "LawEntry", "LAW_TYPES",
           "LAW_WORKSPACE_BYTES_PER_SAMPLE", "N_MAX", "TRIALS_MAX", "FILTER_ORDER_MAX", "SEED_MAX", "VARIANTS_MAX",
           "TOP", "RIG", "ACTUATOR", "SENSOR", "SERIES", "CONTROLLER", "CONTROLLER_KEYS", "PLANT_TABLE",
           "PLANT_KEYS", "ERROR_UNITS", "ORDER_MAX", "TASK", "SEGMENT", "FILTER", "Q_TYPES", "Q_TABLES", "Q_KEYS",
           "VARIANT", "SEEDING", "SEEDING_MODES", "STABILITY", "UNCERTAINTY", "GRID_MEMBERS_MAX", "V_LIMIT_MAX",
           "V_SPAN_MIN", "VERIFY_TOL_MAX_V", "HALF_SPAN"]

#: Memory a configuration may plan to use (trial records + law workspace + NN training set), bytes.
MEMORY_BUDGET_BYTES = 2 * 2**30
#: float64 arrays of length N kept per trial: r, y, y_true, u, v, v_applied (the Trial), y_filtered,
#: u_next (the record). Measured with tracemalloc on ``run_config`` (N = 6000, 20 vs 40 trials):
#: 49.8 B per sample and trial, i.e. 6.2 arrays; 8 is the conservative count.
TRIAL_CHANNELS = 8
#: Most trials in one campaign (all segments of a schedule together).
TRIALS_MAX = 10_000
#: Highest Butterworth order (and highest degree of a coefficient Q-filter).
FILTER_ORDER_MAX = 12
#: Seeds are integers in [0, SEED_MAX).
SEED_MAX = 2**32
#: Most variants in one configuration.
VARIANTS_MAX = 64
#: Most members of a grid uncertainty set of ``[stability.uncertainty]``.
GRID_MEMBERS_MAX = 10_000
#: Largest magnitude of a command limit, V. Amplifier inputs are ±10 V (the industrial standard; the EMPS
#: drive) or less (the ±1.5 V voice coil); 100 V leaves room for a power stage driven directly and refuses
#: absurd limits (±1e300 V scales every tolerance derived from the span to ~1e297 V).
V_LIMIT_MAX = 100.0
#: Smallest command span ``v_max - v_min``, V: 10 mV is two steps of a 12-bit ±10 V DAC; below it the
#: command is quantization noise and the tolerances derived from the span (0.2 %: 20 µV) are below any
#: DAC's resolution (±1e-9 V limits make every QP infeasible).
V_SPAN_MIN = 0.01
#: Largest ``verify_tol_V`` of the independent check of a QP answer, V: 1 mV, about 3 steps of a 16-bit
#: ±10 V DAC (the default is 1e-6 V); a larger tolerance accepts plans beyond the limits by more than the
#: DAC resolves, and ``verify_tol_V = 1e9`` switches the check off.
VERIFY_TOL_MAX_V = 1e-3
#: A margin or tolerance of a constrained law is below half the command span: the band
#: ``[v_min + margin, v_max - margin]`` the plan must keep to is then not empty.
HALF_SPAN = "(v_max − v_min)/2"

_V = "V"


def _thousands(n: int) -> str:
    """``10 000``: an integer as the docs print it."""
    return f"{n:,}".replace(",", " ")


# ----------------------------------------------------------------------------------------------
# Q-filters
# ----------------------------------------------------------------------------------------------
_ZP = Key("zero_phase", "bool", value=True, meaning="apply forwards and backwards (no phase lag)")
Q_TYPES = ("butterworth", "paper-eq20", "coefficients", "none")
#: One table per Q-filter ``type`` (the ``type`` key itself is not in them).
Q_TABLES = {
    "butterworth": Table("q.butterworth", (
        Key("order", "int", 1, FILTER_ORDER_MAX, value=4, meaning="filter order"),
        Key("cutoff_hz", "float", 0.0, "1/(2 ts)", lo_open=True, hi_open=True, value=70.0,
            unit="Hz (the Nyquist frequency is the upper limit)", meaning="cut-off frequency"),
        _ZP), doc="default"),
    "paper-eq20": Table("q.paper-eq20", (_ZP,), doc="paper Eq. 20"),
    "coefficients": Table("q.coefficients", (
        Key("b", "floats", min_len=1, max_len=FILTER_ORDER_MAX + 1, type_text="array of numbers",
            note="1 ≤ `len(b)` ≤ `len(a)`", default="required", meaning="numerator, descending powers of z"),
        Key("a", "floats", min_len=1, max_len=FILTER_ORDER_MAX + 1,
            note="all poles inside the unit circle", default="required",
            meaning="denominator, descending powers of z"),
        _ZP)),
    "none": Table("q.none", (), doc="Q = 1"),
}
#: Every key a Q-filter table may hold (before its type is known).
Q_KEYS = {"type"} | {k for t in Q_TABLES.values() for k in t.allowed()}


def _q(default: str) -> Key:
    return Key("q", "custom", type_text="Q-filter table", default=default,
               meaning='the filter Q of the update; `{type = "none"}`: Q = 1')


# ----------------------------------------------------------------------------------------------
# laws
# ----------------------------------------------------------------------------------------------
_WE = Key("we", "float", 0.0, lo_open=True, default="1.0", meaning="weight of the tracking error")
_WDU = Key("wdu", "float", 0.0, note="`wdu + wu > 0`", default="1e-4", meaning="weight of the trial-to-trial change of u")
_WU = Key("wu", "float", 0.0, note="`wdu + wu > 0`", default="0", meaning="weight of u itself")


@dataclass(frozen=True)
class LawEntry:
    """A law of the registry: its settings class, its table, and its peak workspace per sample (bytes).

    ``workspace_bytes_per_sample``: tracemalloc peak of ``prepare`` plus a campaign at N = 6000, rounded
    up (measured: plant-inversion 253, noilc 261, pd-type 253, gradient 395, constrained-noilc 3270);
    ``noilc`` with ``method = "lifted"`` holds N×N matrices on top: 32 N bytes per sample (measured
    24 N at N = 2000), added by :func:`nnilc_opt.config.memory_estimate`.
    """

    cls: type
    table: Table
    workspace_bytes_per_sample: int


#: The law registry: ``type`` of a law table -> its class, table and workspace.
LAWS: dict[str, LawEntry] = {
    "plant-inversion": LawEntry(PlantInversionILC, Table("law.plant-inversion", (
        Key("beta", "float", 0.0, 2.0, lo_open=True, default="0.8", meaning="learning gain"),
        _q("4th-order 70 Hz zero-phase Butterworth"),
        Key("inversion", "str", choices=("stable", "zpetc"), default='`"stable"`',
            meaning="inverse of the non-minimum-phase part: stable approximation or ZPETC"),
        Key("zpetc_radius", "float", 0.0, 1.0, lo_open=True, default="0.9",
            meaning="zeros outside this radius are treated as non-minimum-phase by ZPETC"))), 512),
    "noilc": LawEntry(NormOptimalILC, Table("law.noilc", (
        _WE, _WDU, _WU,
        Key("method", "str", choices=("riccati", "lifted"), note="(N ≤ 3000: builds N×N matrices)",
            default='`"riccati"`', meaning="Riccati recursion, or the lifted (dense) solution"))), 512),
    "constrained-noilc": LawEntry(ConstrainedNormOptimalILC, Table("law.constrained-noilc", (
        _WE, _WDU, _WU,
        Key("v_min", "float", note=f"V, inside the rig's and the plant's limits, `v_max − v_min` ≥ {V_SPAN_MIN:g} V",
            default="the rig's", meaning="limits of the planned total command"),
        Key("v_max", "float", note=f"V, inside the rig's and the plant's limits, `v_max − v_min` ≥ {V_SPAN_MIN:g} V",
            default="the rig's", meaning="limits of the planned total command"),
        Key("slew_V_per_sample", "float", 0.0, lo_open=True, note=_V, default="none",
            meaning="largest change of the command per sample"),
        Key("u_min", "float", note="`u_min < u_max`", default="none", meaning="bounds of the learned signal"),
        Key("u_max", "float", note="`u_min < u_max`", default="none", meaning="bounds of the learned signal"),
        Key("margin_V", "float", 0.0, HALF_SPAN, hi_open=True, unit=_V, default="0.05",
            meaning="margin kept from the limits"),
        Key("margin_factor", "float", 0.0, lo_open=True, default="1.5",
            meaning="factor on the observed prediction error"),
        Key("margin_min_V", "float", 0.0, HALF_SPAN, hi_open=True, unit=_V, default="0.01",
            meaning="ε₀, the noise floor of the prediction error"),
        Key("margin_max_V", "float", 0.0, HALF_SPAN, hi_open=True, unit=_V, default="95 % of the half range",
            meaning="the largest margin reserved (the trust radius shrinks to fit)"),
        Key("ratio_prior", "float", 0.0, lo_open=True, note="V per mm of predicted output change", default="0.15",
            meaning="the command-to-output ratio assumed before any observation"),
        Key("margin_memory", "int", 1, 100, default="3", meaning="past error ratios the margin takes the largest of"),
        Key("limit_tol_V", "float", 0.0, HALF_SPAN, hi_open=True, unit=_V, default="0.02",
            meaning="tolerance of the `limit-missed` status"),
        Key("max_marked_trials", "int", 1, 1000, default="3",
            meaning="marked trials in a row after which the law holds"),
        Key("backend", "str", choices=("default", *BACKENDS), default='`"default"` (banded)',
            meaning="QP solver (`docs/problem.md`)"),
        Key("verify_tol_V", "float", 0.0, VERIFY_TOL_MAX_V, unit=_V, default="1e-6",
            meaning="tolerance of the independent check of the solution"),
        Key("qp_max_factorizations", "int", 1, 10000, default="none (exact answers, no bound)",
            meaning="work budget of one update on the banded backend (band LU factorizations); past it, "
                    "a bounded fallback (`budget-scaled-step`, `fallback-budget`)"))), 4096),
    "pd-type": LawEntry(PDTypeILC, Table("law.pd-type", (
        Key("kp", "float", 0.0, note="`kp + kd > 0` (kp in mm/mm serial, V/mm parallel)",
            default="0.5 serial, required parallel", meaning="proportional gain"),
        Key("kd", "float", 0.0, note="`kp + kd > 0`", default="0", meaning="derivative gain"),
        _q("4th-order 10 Hz zero-phase Butterworth"))), 512),
    "gradient": LawEntry(GradientILC, Table("law.gradient", (
        Key("beta", "float", 0.0, lo_open=True, default="none: γ/‖G‖²", meaning="step size"),
        Key("gamma", "float", 0.0, 2.0, lo_open=True, hi_open=True, default="1.0",
            meaning="relative step γ of the default β"))), 1024),
}
#: The law types, in the registry's order.
LAW_TYPES = tuple(LAWS)
#: Peak workspace of each law per sample of the horizon, bytes (:class:`LawEntry`).
LAW_WORKSPACE_BYTES_PER_SAMPLE = {name: e.workspace_bytes_per_sample for name, e in LAWS.items()}
#: Longest trial, samples: one trial of the most demanding law within the memory budget,
#: ``MEMORY_BUDGET_BYTES // (8 * TRIAL_CHANNELS + 4096)`` = 516 222 (516 s at 1 kHz).
N_MAX = MEMORY_BUDGET_BYTES // (8 * TRIAL_CHANNELS + max(LAW_WORKSPACE_BYTES_PER_SAMPLE.values()))

# ----------------------------------------------------------------------------------------------
# rig
# ----------------------------------------------------------------------------------------------
ACTUATOR = Table("rig.actuator", (
    Key("M", "float", 0.0, lo_open=True, note="kg", default="1.0", meaning="moving mass"),
    Key("C", "float", 0.0, note="N·s/m", default="60.0", meaning="viscous damping"),
    Key("Ks", "float", 0.0, note="N/m", default="200.0", meaning="spring stiffness"),
    Key("gain", "float", 0.0, lo_open=True, note="N/V", default="80.0", meaning="`Kt·Ka`")))
SENSOR = Table("rig.sensor", (
    Key("noise_std_mm", "float", 0.0, note="mm", default="0.01", meaning="white noise"),
    Key("bits", "int", 0, 32, default="16", meaning="ADC resolution (0: no quantization)"),
    Key("stroke_mm", "float", 0.0, lo_open=True, note="mm", default="400.0", meaning="measurement range")))
SERIES = Table("rig.series", (
    Key("num", "floats", min_len=1, max_len=64), Key("den", "floats", min_len=1, max_len=64),
    Key("domain", "str", choices=("z", "s"), value="z",
        meaning="`\"z\"`: num/den in z at the rig's ts; `\"s\"`: a continuous transfer function (an electrical pole "
                "`1/(tau s + 1)`, a resonance `wr²/(s² + 2ζ wr s + wr²)`), discretized by zero-order hold at ts "
                "(recomputed when ts changes); proper and stable, unit DC gain not required")))
#: Most states of a configured controller or tf/ss plant (and coefficients - 1 of its transfer function).
ORDER_MAX = 32
_CTRL_TYPES = ("preset", "pi", "pid", "tf", "ss")
#: Keys of ``[rig.controller]`` that apply to each controller type (besides ``type``).
CONTROLLER_KEYS = {"preset": (), "pi": ("kp", "ki", "anti_windup", "error_unit"),
                   "pid": ("kp", "ki", "kd", "tf", "anti_windup", "error_unit"),
                   "tf": ("num", "den", "anti_windup", "error_unit"),
                   "ss": ("A", "B", "C", "D", "integrator", "error_unit")}
#: Error units per mm of ``error_unit``.
ERROR_UNITS = {"mm": 1.0, "m": 1e-3, "um": 1e3}
CONTROLLER = Table("rig.controller", (
    Key("type", "str", choices=_CTRL_TYPES, value="preset",
        meaning="the feedback controller, 1-DOF on the error `e = r − y`: the preset's (voice coil: paper Eq. 17 PI "
                "with ki = 0.5 V/(mm s), i.e. `Ki = ki·ts` per sample, kept at any ts; EMPS: its cascade rebuilt at "
                "ts), a PI/PID, a discrete transfer function or state space in z at ts; refused with its closed-loop "
                "poles when it does not stabilize the plant"),
    Key("kp", "float", 0.0, note="V per error unit", default="required (pi, pid)", meaning="proportional gain"),
    Key("ki", "float", 0.0, note="V per (error unit · s)", default="0",
        meaning="integral gain, continuous-time: forward-Euler integrator `I[k+1] = I[k] + ki·ts·e[k]` (paper Eq. 17 "
                "with `Ki = ki·ts`)"),
    Key("kd", "float", 0.0, note="V·s per error unit (pid)", default="0", meaning="derivative gain"),
    Key("tf", "float", 0.0, unit="s", note="(pid)", default="0",
        meaning="derivative filter time constant, backward Euler `D(z) = kd (z − 1)/((tf + ts) z − tf)`; 0: the "
                "unfiltered backward difference"),
    Key("anti_windup", "str", choices=("conditional", "none"), value="conditional",
        meaning="conditional integration: the integrator state (pi/pid; a tf's pole at z = 1) is held on a sample "
                "whose request exceeds a limit when its update drives it further out"),
    Key("error_unit", "str", choices=tuple(ERROR_UNITS), value="mm",
        meaning="the unit of the error the gains (or the tf/ss input) are per"),
    Key("num", "floats", min_len=1, max_len=ORDER_MAX + 1, note="(tf)", default="required (tf)",
        meaning="numerator of C(z), descending powers of z, at ts; `len(num)` ≤ `len(den)` (proper)"),
    Key("den", "floats", min_len=1, max_len=ORDER_MAX + 1, note="(tf)", default="required (tf)",
        meaning="denominator of C(z), leading coefficient ≠ 0"),
    Key("A", "custom", type_text=f"n×n array of numbers, n ≤ {ORDER_MAX} (ss)", default="required (ss)",
        meaning="discrete state space at ts: `x[k+1] = A x[k] + B e[k]`, `v[k] = C x[k] + D e[k]`"),
    Key("B", "floats", min_len=1, max_len=ORDER_MAX, note="(ss)", default="required (ss)", meaning="input column"),
    Key("C", "floats", min_len=1, max_len=ORDER_MAX, note="(ss)", default="required (ss)", meaning="output row"),
    Key("D", "float", note="V per error unit (ss)", value=0.0, meaning="feedthrough"),
    Key("integrator", "int", 0, ORDER_MAX - 1, note="(ss)", default="none",
        meaning="index of the state the conditional anti-windup holds")))
_PLANT_TYPES = ("rigid-body", "tf", "ss")
#: Keys of ``[rig.plant]`` that apply to each plant type (besides ``type``).
PLANT_KEYS = {"rigid-body": ("M", "C", "Ks", "gain"), "tf": ("num", "den", "domain"),
              "ss": ("A", "B", "C", "D", "domain")}
PLANT_TABLE = Table("rig.plant", (
    Key("type", "str", choices=_PLANT_TYPES, value="rigid-body",
        meaning="the plant from command (V) to position (mm): the rigid body `M x'' + C x' + Ks x = gain·v_eff − "
                "F_friction` (the keys of `[rig.actuator]`, an alias: give one of the two), or a transfer function "
                "or state space of any order (no friction: friction must be `\"none\"`; for friction use "
                "`\"rigid-body\"` with the extra dynamics in `[rig.series]`)"),
    Key("M", "float", 0.0, lo_open=True, note="kg (rigid-body)", default="preset's", meaning="moving mass"),
    Key("C", "custom", type_text="number ≥ 0, N·s/m (rigid-body); array of numbers (ss)",
        default="preset's (rigid-body); required (ss)", meaning="viscous damping (rigid-body); output row, mm (ss)"),
    Key("Ks", "float", 0.0, note="N/m (rigid-body)", default="preset's", meaning="spring stiffness (0: integrating)"),
    Key("gain", "float", 0.0, lo_open=True, note="N/V (rigid-body)", default="preset's", meaning="`Kt·Ka`"),
    Key("num", "floats", min_len=1, max_len=ORDER_MAX, note="(tf)", default="required (tf)",
        meaning="numerator of G, V → mm, descending powers; strictly proper: `len(num)` < `len(den)` (an improper "
                "or biproper G is refused)"),
    Key("den", "floats", min_len=2, max_len=ORDER_MAX + 1, note="(tf)", default="required (tf)",
        meaning="denominator of G, leading coefficient ≠ 0"),
    Key("A", "custom", type_text=f"n×n array of numbers, n ≤ {ORDER_MAX} (ss)", default="required (ss)",
        meaning="`x' = A x + B v` (s) or `x[k+1] = A x[k] + B v[k]` (z), `y_mm = C x`"),
    Key("B", "floats", min_len=1, max_len=ORDER_MAX, note="(ss)", default="required (ss)", meaning="input column"),
    Key("D", "float", note="(ss)", value=0.0, meaning="must be 0 (a strictly proper plant)"),
    Key("domain", "str", choices=("s", "z"), value="s",
        meaning="`\"s\"`: continuous, discretized by zero-order hold at ts; `\"z\"`: discrete at ts")))
RIG = Table("rig", (
    Key("preset", "str", choices=tuple(sorted(RIG_PRESETS)), value="voice-coil",
        meaning="the base rig (`docs/rig-model.md`)"),
    Key("ts", "float", 0.0, 1.0, lo_open=True, unit="s", default="preset's (1e-3)",
        meaning="sampling time of the loop (the controller, the log, the learned signal). Given without "
                "`[rig.controller]`, the preset's controller is rebuilt at ts: the voice-coil PI keeps kp = 0.12 V/mm "
                "and its continuous ki = 0.5 V/(mm s) (`Ki = ki·ts` per sample; paper Eq. 17: 0.5e-3 at 1 ms), the "
                "EMPS cascade its kp, kv"),
    Key("controller", "table", sub=CONTROLLER),
    Key("plant", "table", sub=PLANT_TABLE),
    Key("friction", "str", choices=tuple(sorted(FRICTION_PRESETS)), default="preset's",
        meaning="friction model preset"),
    Key("architecture", "str", choices=("serial", "parallel"), value="serial",
        meaning="`u` added to the reference (mm) or to the PI output (V)"),
    Key("v_min", "float", -V_LIMIT_MAX, 0.0, unit=_V, note=f"`v_max − v_min` ≥ {V_SPAN_MIN:g} V",
        default="preset's (±1.5 V; EMPS ±10 V)", meaning="lower limit of the total command"),
    Key("v_max", "float", 0.0, V_LIMIT_MAX, unit=_V, note=f"`v_max − v_min` ≥ {V_SPAN_MIN:g} V",
        default="preset's (±1.5 V; EMPS ±10 V)", meaning="upper limit of the total command"),
    Key("name", "str", default="preset name", meaning="label of the rig"),
    Key("actuator", "table", sub=ACTUATOR),
    Key("sensor", "table", sub=SENSOR),
    Key("friction_params", "custom", label="`friction_params.*`", type_text="numbers", default="preset's",
        meaning="overrides of the chosen friction model: LuGre `sigma0` > 0, `sigma1` ≥ 0, `sigma2` ≥ 0, `Fc` > 0, "
                "`Fs` ≥ `Fc`, `vs` > 0; static `Fc` ≥ 0, `Fs` ≥ `Fc`, `vs` > 0, `Fv` ≥ 0, `v_eps` > 0, `offset` "
                'finite. Refused for `friction = "none"`'),
    Key("delay_samples", "int", 0, 1000, value=0,
        meaning="an unmodelled delay of the command: the actuator receives the applied command of "
                "`delay_samples` samples before (usually in `[plant]`: the true plant)"),
    Key("series", "table", sub=SERIES, label="`series`", type_text='`{num = [...], den = [...], domain = "z" | "s"}`',
        default="none",
        meaning="a transfer function (descending powers) between the amplifier and the actuator: a resonance, an "
                "electrical pole, an all-pass; proper and stable. `domain = \"z\"` (default): in z at the rig's "
                "sampling time; `domain = \"s\"`: continuous, discretized by zero-order hold at ts (recomputed when "
                "ts changes), unit DC gain not required")))

# ----------------------------------------------------------------------------------------------
# task, filter, seeding, variants
# ----------------------------------------------------------------------------------------------
_REFERENCE = ("one of `sine:FREQ_HZ:AMP_MM[:PHASE_DEG[:OFFSET_MM]]`, `smooth-sine:...` (same, faded in: starts at "
              "rest, recommended on hardware), `triangle:...` (same, rounded corners), `multisine:F1:A1,F2:A2[,...]` "
              "(faded in), `p2p:STROKE_MM:MOVE_S:DWELL_S` (minimum-jerk moves 0 → stroke → 0 with dwells), "
              "`csv:PATH[:COLUMN]` (mm, one value per sample, exactly `duration_s / ts` rows; PATH relative to the "
              "config file); frequencies > 0 and below the Nyquist frequency (500 Hz), amplitudes > 0. `sine:` and "
              "`triangle:` start with a velocity step: `run` prints a warning")
SEGMENT = Table("task.schedule", (
    Key("reference", "custom", type_text="string"),
    Key("trials", "int", 1, TRIALS_MAX)))
TASK = Table("task", (
    Key("reference", "custom", type_text="string", default="required unless `schedule`", meaning=_REFERENCE),
    Key("trials", "int", 1, TRIALS_MAX, value=20, meaning="trials on `reference`"),
    Key("duration_s", "custom", type_text=f"number in [2 ts, {N_MAX / 1000:g}] s", value=6.0,
        meaning="trial length (the same for every segment)"),
    Key("schedule", "custom", type_text="array of tables `{reference, trials}`",
        meaning=f"segments run in order; replaces `reference`/`trials` (giving both is an error); at most "
                f"{_thousands(TRIALS_MAX)} trials in all")))
FILTER = Table("filter", (
    Key("mode", "str", choices=("none", "kalman", "rts"), value="none",
        meaning="no filter, causal Kalman filter, RTS smoother (whole trial, zero lag)"),
    Key("model", "str", choices=FILTER_MODELS, value="actuator",
        meaning="nominal plant driven by the command (paper Table 2); constant velocity; the actuator plus a "
                "friction-force state; the same with the previous trial's smoothed force estimate as a known input"),
    Key("Qn", "custom", type_text="2×2 array of numbers, symmetric positive semi-definite, mm², (mm/s)² per sample",
        default="`[[1e-5, 0], [0, 1e4]]` (paper Table 2) for `actuator`/`kinematic`; `[[0, 0], [0, 1]]` for "
                "`disturbance`/`trial-to-trial`", meaning="process noise of position and velocity"),
    Key("R", "float", 0.0, lo_open=True, unit="mm²",
        default="1.0 (paper Table 2) for `actuator`/`kinematic`; the rig's sensor variance `noise_std_mm² + "
                "LSB²/12` for `disturbance`/`trial-to-trial`", meaning="measurement-noise variance"),
    Key("Qd", "float", 0.0, unit="N² per sample", default="1.0",
        meaning="variance of the force state's increment (random walk) or driving noise (Gauss-Markov); for "
                "`trial-to-trial` the trial-to-trial change (the study uses 0.01)"),
    Key("disturbance", "str", choices=("random-walk", "gauss-markov"), value="random-walk",
        meaning="force-state dynamics: `d+ = d + w`, or `d+ = e^(-ts/tau_s) d + w`"),
    Key("tau_s", "float", 0.0, lo_open=True, unit="s", default="0.05",
        meaning="correlation time of the Gauss-Markov force (unused for a random walk)"),
    Key("gain", "str", choices=("time-varying", "steady-state"), value="time-varying",
        meaning="optimal gains from `P0 = 0`, or the DARE gain from the first sample")))
SEEDING_MODES = ("linear+nn", "linear", "nn", "zero")
SEEDING = Table("seeding", (
    Key("mode", "str", choices=SEEDING_MODES, default='`"linear+nn"`',
        meaning="paper Eq. 9, `u_l` alone (the ablation), the network alone, zero"),
    Key("online", "bool", default="false", meaning="fine-tune the network at every reference change"),
    Key("online_epochs", "int", 0, 100_000, default="20"),
    Key("online_time_budget_s", "float", 0.0, 3600.0, lo_open=True, unit="s", default="5.0"),
    Key("domain_policy", "str", choices=("blend", "fallback", "ignore"), default='`"blend"`',
        meaning="a reference outside the network's training domain: the network only where covered (blend), the "
                "linear part below `min_coverage` (fallback), or the paper's seed regardless (ignore); `docs/nn.md`, "
                '"Domain, generalization and training"'),
    Key("min_coverage", "float", 0.0, 1.0, default="0.9", meaning='coverage below which `"fallback"` seeds the linear part alone'),
    Key("blend_window_s", "float", 0.0, 10.0, unit="s", default="0.05", meaning='smoothing of the `"blend"` weight')))
_ORC = ("keep", "zero")
VARIANT = Table("variants.NAME", (
    Key("law", "custom", type_text="law table (required)"),
    Key("filter", "custom", type_text="filter table", default="the top-level `[filter]`"),
    Key("seeding", "custom", type_text="seeding table (below)", default="none: a conventional variant"),
    Key("on_reference_change", "str", choices=_ORC, default="the top-level `on_reference_change`")))
TOP = Table("", (
    Key("name", "str", meaning="label of the campaign"),
    Key("description", "str", meaning="free text"),
    Key("seed", "int", 0, SEED_MAX, hi_open=True, value=0,
        meaning="trial `j` uses sensor-noise seed `seed + j`; NN training trials `seed + 7919`"),
    Key("on_reference_change", "str", choices=_ORC, value="keep",
        meaning="keep the learned signal at a reference change, or reset it; the default of every variant"),
    Key("seeding", "custom", label="`[seeding]`", type_text="table",
        meaning="NN seeding of the single `[law]` (same keys as `[variants.NAME.seeding]`); not allowed with "
                "`[variants]`"),
    *(Key(t, "custom", hidden=True) for t in ("rig", "plant", "task", "law", "filter", "variants", "nn",
                                             "stability", "sweep"))))

# ----------------------------------------------------------------------------------------------
# stability
# ----------------------------------------------------------------------------------------------
_BOUND = dict(lo=0.0, hi=1.0, hi_open=True, value=0.2, meaning="relative bounds of the uncertain actuator parameters")
UNCERTAINTY = Table("stability.uncertainty", (
    *(Key(k, "float", **_BOUND) for k in ("M", "C", "Ks")),
    Key("gain", "float", **{**_BOUND, "meaning": "relative bound of the plant's gain: the actuator's `Kt·Ka` "
                            "(rigid-body), the gain of a tf/ss `[rig.plant]`"}),
    Key("poles", "float", 0.0, 1.0, hi_open=True, value=0.0,
        meaning="relative change of every pole and zero frequency of a tf/ss plant and of a continuous "
                "(`domain = \"s\"`) series filter: members `A (1 + d)`, `B (1 + d)` of the continuous model (a "
                "discrete plant through its continuous equivalent); M, C, Ks apply to a rigid-body plant only"),
    Key("max_delay", "int", 0, 100, value=0, meaning="largest unmodelled delay, samples"),
    Key("delay_location", "str", choices=("output", "input"), value="output", meaning="`docs/stability.md`"),
    Key("method", "str", choices=("grid", "montecarlo"), value="grid"),
    Key("grid_points", "int", 2, 11, value=3,
        meaning="points per uncertain parameter; the grid (`grid_points^k × (max_delay + 1)`, k = parameters with a "
                f"bound > 0) has at most {_thousands(GRID_MEMBERS_MAX)} members"),
    Key("n", "int", 1, 10_000, value=64, meaning="Monte-Carlo members"),
    Key("seed", "int", 0, SEED_MAX, hi_open=True, value=0, meaning="Monte-Carlo draw"),
    Key("include_nominal", "bool", value=True, meaning="always include the unperturbed plant")))
STABILITY = Table("stability", (
    Key("N", "int", 2, N_MAX, default="the task's N, or 6000", meaning="horizon of the lifted check (`--N` overrides)"),
    Key("uncertainty", "table", sub=UNCERTAINTY)))
