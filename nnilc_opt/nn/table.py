"""The ``[nn]`` table of a run configuration, declared in the configuration schema.

:data:`NN` is registered with :func:`nnilc_opt.config.schema.register_table`, so ``docs/config.md``'s
``[nn]`` key table is generated from it, and :func:`nnilc_opt.nn.workflow.validate_nn` parses its
keys with it (the ranges live here only). No torch import.
"""

from __future__ import annotations

from ..config import SEED_MAX, TRIALS_MAX
from ..config.schema import Key, Table, register_table

__all__ = ["NN", "TRAIN_FREQUENCIES", "REFERENCES_MAX", "PRESET_NAMES", "TRAINING_BUDGET_S",
           "TRIAL_SECONDS_PER_SAMPLE", "EPOCH_SECONDS_PER_SAMPLE"]

#: Most training references (sines) of one ``[nn]`` table.
REFERENCES_MAX = 1000
#: Longest training a configuration may plan, s (4 h): a training beyond it is refused when the file is
#: loaded, with its estimate ``references × N × (train_trials × TRIAL + epochs × EPOCH)``.
TRAINING_BUDGET_S = 4 * 3600
#: Time of one sample of a training trial (nonlinear simulation and the law's update), s: measured 5.2 µs
#: (plant inversion, voice coil, N = 6000, the 2-core test machine); the estimate takes 2 µs, a lower bound
#: on a faster machine, so that only trainings certainly beyond the budget are refused.
TRIAL_SECONDS_PER_SAMPLE = 2e-6
#: Time of one sample in one epoch of the network's training (Adam, batch 128, 8-16-8), s: measured 19 µs
#: on the same machine; the estimate takes 0.5 µs (a lower bound).
EPOCH_SECONDS_PER_SAMPLE = 5e-7
#: The training designs of ``preset`` (:data:`nnilc_opt.nn.workflow.PRESETS`, in its order).
PRESET_NAMES = ("paper", "default")

_HZ = dict(lo=0.0, hi="1/(2 ts)", lo_open=True, hi_open=True, unit="Hz")
TRAIN_FREQUENCIES = Table("nn.train_frequencies_hz", (
    Key("start", "float", value=0.5, **_HZ),
    Key("stop", "float", value=0.9, **_HZ),
    Key("count", "int", 1, REFERENCES_MAX, value=30)))

NN = register_table(Table("nn", (
    Key("model", "str", type_text="string (path)",
        meaning="a saved effort model (`TrainedEffortModel.save`), relative to the config file"),
    Key("train_law", "custom", type_text="law table",
        meaning="the law run to convergence on each training reference (on the simulated `[plant]`)"),
    Key("preset", "str", choices=PRESET_NAMES, default='`"default"`',
        meaning="training design when no `train_*` key is given: 20 sines 0.4–1.0 Hz × 8–24 mm and 6 triangles, or "
                "the paper's 30 sines 0.5–0.9 Hz at 20 mm (`docs/nn.md`)"),
    Key("train_frequencies_hz", "table", sub=TRAIN_FREQUENCIES, label="`train_frequencies_hz`",
        type_text="table `{start, stop, count}`: numbers in (0, 500) Hz, `stop ≥ start`; `count` integer in "
                  f"[1, {REFERENCES_MAX}]", default="`{0.5, 0.9, 30}`",
        meaning="sine frequencies of the training references"),
    Key("train_references", "custom", type_text=f"array of 1–{REFERENCES_MAX} reference strings",
        meaning="instead of `train_frequencies_hz` (not both)"),
    Key("train_amplitude_mm", "float", 0.0, lo_open=True, unit="mm", default="20.0",
        meaning="amplitude of the `train_frequencies_hz` sines"),
    Key("exclude_frequencies_hz", "floats", 0.0, min_len=0, max_len=REFERENCES_MAX, note="Hz", default="`[]`",
        meaning="drop training frequencies within `exclude_width_hz` of these"),
    Key("exclude_width_hz", "float", 0.0, unit="Hz", default="0.0"),
    Key("train_trials", "int", 1, TRIALS_MAX, default="15", meaning="trials to convergence per training reference"),
    Key("hidden", "custom", type_text="array of 1–16 integers in [1, 1024]", default="`[8, 16, 8]`",
        meaning="neurons per hidden layer"),
    Key("third_activation", "str", choices=("relu", "linear"), default='`"relu"`',
        meaning="activation of the third hidden layer"),
    Key("features", "custom",
        type_text='array of 1–4 of `"position"`, `"velocity"`, `"acceleration"`, `"sign_velocity"`',
        default='`["position", "velocity"]`', meaning="network inputs (`docs/nn.md`)"),
    Key("v_smooth_mm_s", "float", 0.0, lo_open=True, unit="mm/s", default="1.0",
        meaning="scale of the `sign_velocity` feature `tanh(v / v_smooth_mm_s)`"),
    Key("epochs", "int", 1, 100_000, default="100"),
    Key("batch_size", "int", 1, 2**20, default="128"),
    Key("learning_rate", "float", 0.0, 1.0, lo_open=True, default="1e-3", meaning="Adam step"),
    Key("seed", "int", 0, SEED_MAX, hi_open=True, default="0", meaning="torch generator seed"),
    Key("num_threads", "int", 1, 256, default="1", meaning="torch threads"),
    Key("activation", "str", choices=("relu", "tanh", "sigmoid", "gelu", "silu", "elu", "softplus"),
        default='`"relu"`', meaning="hidden-layer activation")),
    doc="how the effort network is obtained"))
