"""Tests of nnilc_opt.nn: features, settings, exact training maths, determinism, files, accuracy."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch

from nnilc_opt import nn
from nnilc_opt.benchmarks.nn import bench_cases
from nnilc_opt.nn import io as nn_io
from nnilc_opt.nn import train as nn_train
from nnilc_opt.errors import ConfigError, ModelFileError, ParameterError, SignalError

TS = 1e-3


def sines(n_refs: int, n_samples: int, seed_shift: float = 0.0) -> list[np.ndarray]:
    t = np.arange(n_samples) * TS
    out = []
    for j in range(n_refs):
        f = 0.5 + 1.5 * j / max(n_refs - 1, 1) + seed_shift
        a = 10.0 + 20.0 * ((j * 7) % n_refs) / max(n_refs - 1, 1)
        out.append(a * np.sin(2 * np.pi * f * t))
    return out


def friction_map(r: np.ndarray) -> np.ndarray:
    """u_n(v) = Fc tanh(v / 0.5) + Fv v with Fc = 0.3 V, Fv = 0.002 V s/mm (v in mm/s)."""
    v = np.gradient(r, TS, edge_order=2)
    return 0.3 * np.tanh(v / 0.5) + 0.002 * v


def small_data(n_refs: int = 3, n_samples: int = 400) -> tuple[list[np.ndarray], list[np.ndarray]]:
    refs = sines(n_refs, n_samples)
    return refs, [friction_map(r) for r in refs]


SMALL = nn.NNSettings(epochs=3, batch_size=64)


@pytest.fixture(scope="module")
def small_model() -> nn.TrainedEffortModel:
    refs, tgts = small_data()
    return nn.fit(refs, tgts, TS, SMALL)


def params_bytes(model: nn.TrainedEffortModel) -> bytes:
    return b"".join(a.tobytes() for a in model.state_dict().values())


# --------------------------------------------------------------------------- settings


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"hidden": ()}, "hidden must be a non-empty tuple"),
        ({"hidden": (8, 0, 8)}, "hidden must be"),
        ({"hidden": (8, 2.5)}, "hidden must be"),
        ({"third_activation": "tanh"}, "third_activation must be 'relu' or 'linear'"),
        ({"hidden": (8, 16), "third_activation": "linear"}, "needs at least 3 hidden layers"),
        ({"features": ("position", "jerk")}, "features contains 'jerk'"),
        ({"features": ()}, "at least one feature"),
        ({"features": "position"}, "features must be a tuple"),
        ({"features": ("velocity", "velocity")}, "must not repeat"),
        ({"v_smooth_mm_s": 0.0}, "v_smooth_mm_s must be a finite float > 0"),
        ({"v_smooth_mm_s": float("nan")}, "v_smooth_mm_s"),
        ({"epochs": 0}, "epochs must be an int >= 1"),
        ({"epochs": 2.0}, "epochs must be an int"),
        ({"batch_size": 0}, "batch_size must be an int >= 1"),
        ({"batch_size": True}, "batch_size must be an int"),
        ({"learning_rate": -1e-3}, "learning_rate must be a finite float > 0"),
        ({"learning_rate": float("inf")}, "learning_rate"),
        ({"seed": -1}, "seed must be an int >= 0"),
        ({"num_threads": 0}, "num_threads must be an int >= 1"),
    ],
)
def test_settings_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        nn.NNSettings(**kwargs)


def test_settings_defaults_are_the_papers_and_round_trip() -> None:
    s = nn.NNSettings()
    assert s.hidden == (8, 16, 8) and s.epochs == 100 and s.batch_size == 128
    assert s.features == ("position", "velocity")
    assert s.activations == ("relu", "relu", "relu", "linear")
    assert nn.NNSettings(third_activation="linear").activations == ("relu", "relu", "linear", "linear")
    assert s.layer_sizes() == (2, 8, 16, 8, 1)
    assert nn.NNSettings(hidden=[4, 4]).hidden == (4, 4)
    assert nn.NNSettings.from_dict(json.loads(json.dumps(s.to_dict()))) == s
    with pytest.raises(ConfigError, match="unknown NNSettings fields"):
        nn.NNSettings.from_dict({"epochz": 3})


# --------------------------------------------------------------------------- features


def test_features_exact_on_sampled_sine() -> None:
    w, n = 2 * np.pi * 3.0, 2000
    t = np.arange(n) * TS
    r = 7.0 * np.sin(w * t)
    x = nn.reference_features(r, TS, ("position", "velocity", "acceleration", "sign_velocity"), 2.0)
    assert x.shape == (n, 4)
    np.testing.assert_array_equal(x[:, 0], r)
    # discrete identities of the central differences on a sine
    v_exact = 7.0 * np.cos(w * t) * np.sin(w * TS) / TS
    a_exact = -7.0 * np.sin(w * t) * (2 * np.sin(w * TS / 2) / TS) ** 2
    np.testing.assert_allclose(x[1:-1, 1], v_exact[1:-1], rtol=0, atol=1e-9 * np.abs(v_exact).max())
    np.testing.assert_allclose(x[1:-1, 2], a_exact[1:-1], rtol=0, atol=1e-8 * np.abs(a_exact).max())
    # second-order accurate against the continuous derivatives everywhere (edges included)
    np.testing.assert_allclose(x[:, 1], 7.0 * w * np.cos(w * t), atol=1e-3 * 7.0 * w)
    np.testing.assert_allclose(x[:, 2], -7.0 * w**2 * np.sin(w * t), atol=1e-3 * 7.0 * w**2)
    np.testing.assert_array_equal(x[:, 3], np.tanh(x[:, 1] / 2.0))


def test_features_exact_on_cubic_including_edges() -> None:
    t = np.arange(50) * TS
    r = 1.0 + 2.0 * t + 3.0 * t**2  # quadratic: velocity exact everywhere
    v = nn.reference_features(r, TS, ("velocity",))[:, 0]
    np.testing.assert_allclose(v, 2.0 + 6.0 * t, rtol=1e-9)
    r3 = 1.0 + 2.0 * t + 3.0 * t**2 + 4.0 * t**3 * 1e3  # cubic: acceleration edges exact
    a = nn.reference_features(r3, TS, ("acceleration",))[:, 0]
    np.testing.assert_allclose(a, 6.0 + 24.0e3 * t, rtol=1e-6)


def test_feature_column_order_follows_settings() -> None:
    r = sines(1, 100)[0]
    x = nn.reference_features(r, TS, ("velocity", "position"))
    np.testing.assert_array_equal(x[:, 1], r)


@pytest.mark.parametrize(
    ("r", "ts", "features", "exc", "match"),
    [
        (np.zeros((3, 5)), TS, ("position",), SignalError, r"r: expected a 1-D signal, got shape \(3, 5\)"),
        (np.zeros(3), TS, ("position",), SignalError, "r: expected at least 4 samples, got 3"),
        (np.array([0.0, 1.0, np.nan, 2.0, 3.0]), TS, ("position",), SignalError, "NaN or inf at sample 2"),
        (["a", "b", "c", "d"], TS, ("position",), SignalError, "r: expected a real numeric array, got list"),
        (np.zeros(10), 0.0, ("position",), ParameterError, "ts must be a finite sampling time > 0"),
        (np.zeros(10), TS, ("speed",), ConfigError, "features contains 'speed'"),
    ],
)
def test_feature_input_errors(r, ts, features, exc, match) -> None:
    with pytest.raises(exc, match=match):
        nn.reference_features(r, ts, features)


def test_normalizer_round_trip_and_constant_column() -> None:
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.normal(3.0, 2.0, 500), np.full(500, 4.0)])
    u = rng.normal(-1.0, 0.5, 500)
    norm = nn.Normalizer.from_data(x, u)
    z = norm.normalize_features(x)
    np.testing.assert_allclose(z[:, 0].mean(), 0.0, atol=1e-12)
    np.testing.assert_allclose(z[:, 0].std(), 1.0, rtol=1e-12)
    assert norm.feature_std[1] == 1.0 and np.all(z[:, 1] == 0.0)
    np.testing.assert_allclose(norm.denormalize_targets(norm.normalize_targets(u)), u, rtol=0, atol=1e-14)
    with pytest.raises(ValueError):
        norm.feature_mean[0] = 1.0  # frozen arrays


# --------------------------------------------------------------------------- exact training maths


@pytest.mark.parametrize("third", ["relu", "linear"])
def test_trainer_gradient_equals_central_differences(third: str) -> None:
    """The trainer's flat gradient (leaves sharing the flat storage, grads viewing one buffer) is the
    batch-MSE gradient: central differences on every parameter agree to 1e-7 relative."""
    s = nn.NNSettings(third_activation=third, features=("position", "velocity", "acceleration"))
    sizes, acts = s.layer_sizes(), s.activations
    state = nn_train.new_state(sizes, 3)
    gen = torch.Generator().manual_seed(4)
    # every bias non-zero: with zero biases a row whose previous layer is all dead sits exactly on a
    # ReLU kink, where autograd's one-sided 0 and the central difference rightly disagree
    state.params += 0.05 * torch.randn(state.params.shape, dtype=torch.float64, generator=gen)
    x = torch.randn(37, 3, dtype=torch.float64, generator=gen)
    y = torch.randn(37, 1, dtype=torch.float64, generator=gen)
    step = nn_train.AutogradStep(state, sizes, acts, 1e-3)
    with torch.enable_grad():
        step.backward(step.loss(x, y))
    grad = step.grad.clone()

    def loss(flat):
        return float(torch.mean((nn_train.forward(flat, sizes, acts, x) - y) ** 2))

    h = 1e-6
    fd = torch.empty_like(grad)
    for i in range(grad.numel()):
        e = torch.zeros_like(grad)
        e[i] = h
        fd[i] = (loss(state.params + e) - loss(state.params - e)) / (2 * h)
    np.testing.assert_allclose(grad.numpy(), fd.numpy(), rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("activation", ["relu", "tanh", "gelu"])
@pytest.mark.parametrize("path", ["scripted", "eager kernel", "python step"])
def test_default_loop_takes_the_steps_of_a_plain_torch_loop_bitwise(activation, path, monkeypatch) -> None:
    """The default trainer (one flat leaf whose storage the layers share, gradients accumulated into one
    buffer, one fused Adam, the mini-batch loop in TorchScript seeded with the MSE's output gradient) is
    an implementation detail: it gives bit for bit the weights of the loop a user would write with
    separate leaves, ``mse_loss(...).backward()``, ``zero_grad(set_to_none=True)`` and
    ``Adam(fused=True).step()`` on the same permutations, for any activation; so do the same loop run
    eagerly (no TorchScript) and the one-step-from-Python path; a wrong gradient view, seed or a skipped
    zeroing would not. Each epoch ends with a partial batch (2 x 300 rows in batches of 64)."""
    from nnilc_opt.nn import epoch as nn_epoch

    if path == "eager kernel":
        monkeypatch.setattr(nn_epoch, "kernel", lambda scripted=True, name="batches": getattr(nn_epoch, name))
    elif path == "python step":
        monkeypatch.setattr(nn_train, "_kernel_runs", lambda group: False)
    refs, tgts = small_data(2, 300)
    s = nn.NNSettings(epochs=2, batch_size=64, activation=activation)
    model = nn.fit(refs, tgts, TS, s)
    x = torch.from_numpy(model.normalizer.normalize_features(model.train_features))
    y = torch.from_numpy(model.normalizer.normalize_targets(model.train_targets)).reshape(-1, 1)
    sizes, n = s.layer_sizes(), x.shape[0]
    prev = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        gen = torch.Generator().manual_seed(s.seed)
        w0, b0 = nn_train.layer_views(nn_train.init_params(sizes, gen), sizes)
        leaves = [t.clone().requires_grad_(True) for pair in zip(w0, b0) for t in pair]
        adam = torch.optim.Adam(leaves, lr=s.learning_rate, fused=True)
        for _ in range(s.epochs):
            perm = torch.randperm(n, generator=gen)
            xs, ys = x[perm], y[perm]
            for i in range(0, n, s.batch_size):
                h = xs[i : i + s.batch_size]
                for l in range(len(sizes) - 1):
                    h = torch.nn.functional.linear(h, leaves[2 * l], leaves[2 * l + 1])
                    if l < len(sizes) - 2:
                        h = nn_train.activation_function(activation)(h)
                loss = torch.nn.functional.mse_loss(h, ys[i : i + s.batch_size])
                adam.zero_grad(set_to_none=True)
                loss.backward()
                adam.step()
    finally:
        torch.set_num_threads(prev)
    expected = torch.cat([p.detach().reshape(-1) for p in leaves])
    assert torch.equal(model.state.params, expected)
    m_plain = torch.cat([adam.state[p]["exp_avg"].reshape(-1) for p in leaves])
    assert torch.equal(model.state.m, m_plain)
    assert model.training.steps == s.epochs * 10 == int(adam.state[leaves[0]]["step"])


LOCKSTEP_VARIANTS = (
    dict(),
    dict(third_activation="linear"),
    dict(features=("position", "velocity", "sign_velocity")),
    dict(features=("position", "velocity", "acceleration"), seed=3),
)


def test_fit_many_trains_each_network_as_fit_does() -> None:
    """Lock-step training is fit's algorithm per network (own initialization, own permutations, own
    batch-mean gradient, padded inputs that stay zero): after two epochs every network equals its own
    fit to rounding (measured 1e-15), while networks of other seeds or inputs differ by orders more; the
    training record (steps, epochs, curve, final loss) is fit's."""
    refs, tgts = small_data(3, 700)
    base = nn.NNSettings(epochs=2, batch_size=64)
    settings = [dataclasses.replace(base, **kw) for kw in LOCKSTEP_VARIANTS]
    many = nn.fit_many(refs, tgts, TS, settings, labels=["a", "b", "c"])
    alone = [nn.fit(refs, tgts, TS, s, labels=["a", "b", "c"]) for s in settings]
    assert [m.features for m in many] == [s.features for s in settings]
    for m, a in zip(many, alone):
        assert m.state.params.shape == a.state.params.shape
        assert float((m.state.params - a.state.params).abs().max()) < 1e-12
        assert float((m.state.v - a.state.v).abs().max()) < 1e-12
        assert (m.training.steps, m.training.epochs_run) == (a.training.steps, a.training.epochs_run)
        assert m.training.loss_curve == pytest.approx(a.training.loss_curve, rel=1e-10)
        assert m.training.final_loss == pytest.approx(a.training.final_loss, rel=1e-10)
        assert m.domain.references == a.domain.references == ("a", "b", "c")
        assert np.allclose(m.predict(refs[0], TS), a.predict(refs[0], TS), rtol=0, atol=1e-12)
    # the networks really are different networks (a shared permutation or weight would not show this)
    assert float((many[0].state.params[:10] - many[3].state.params[:10]).abs().max()) > 1e-3
    d01 = np.max(np.abs(many[0].predict(refs[0], TS) - many[1].predict(refs[0], TS)))
    assert d01 > 1e-6


def test_fit_many_scripted_loop_equals_its_steps_from_python(monkeypatch) -> None:
    """The lock-step trainer's TorchScript loop takes the steps of :meth:`LockstepStep.__call__` from
    Python, bit for bit (weights, moments, loss curve), on a group with a masked ReLU layer and padded
    inputs."""
    from nnilc_opt.nn import lockstep

    refs, tgts = small_data(3, 300)
    base = nn.NNSettings(epochs=2, batch_size=64)
    settings = [dataclasses.replace(base, **kw) for kw in LOCKSTEP_VARIANTS]
    scripted = nn.fit_many(refs, tgts, TS, settings)
    monkeypatch.setattr(lockstep, "_kernel_runs", lambda group: False)
    stepped = nn.fit_many(refs, tgts, TS, settings)
    for a, b in zip(scripted, stepped):
        assert torch.equal(a.state.params, b.state.params) and torch.equal(a.state.v, b.state.v)
        assert a.training.loss_curve == b.training.loss_curve and a.training.steps == b.training.steps == 30


@pytest.mark.parametrize("change, field", [
    (dict(epochs=3), "epochs"), (dict(batch_size=32), "batch_size"), (dict(learning_rate=1e-2), "learning_rate"),
    (dict(hidden=(8, 8, 8)), "hidden"),
    (dict(activation="tanh"), "activations"),
])
def test_fit_many_refuses_a_group_that_cannot_train_together(change, field) -> None:
    refs, tgts = small_data(1, 200)
    base = nn.NNSettings(epochs=2, batch_size=64)
    try:
        other = dataclasses.replace(base, **change)
    except (ConfigError, ParameterError, TypeError):  # a field this NNSettings spells otherwise
        pytest.skip(f"NNSettings has no {field} of that form")
    with pytest.raises(ParameterError, match=rf"settings\[1\]\.{field}"):
        nn.fit_many(refs, tgts, TS, [base, other])
    with pytest.raises(ParameterError, match="at least one"):
        nn.fit_many(refs, tgts, TS, [])


def test_minibatch_semantics_partial_batch_kept() -> None:
    refs, tgts = small_data(1, 130)  # 130 rows, batch 64 -> 64, 64, 2
    m = nn.fit(refs, tgts, TS, nn.NNSettings(epochs=2, batch_size=64))
    run = m.training.runs[-1]
    assert (run.batches, run.epochs_completed, m.training.steps) == (6, 2, 6)
    assert not run.stopped_by_budget and run.kind == "fit"


# --------------------------------------------------------------------------- determinism and global state


def test_determinism_same_seed_identical_different_seed_differs() -> None:
    refs, tgts = small_data()
    a = nn.fit(refs, tgts, TS, SMALL)
    b = nn.fit(refs, tgts, TS, SMALL)
    c = nn.fit(refs, tgts, TS, dataclasses.replace(SMALL, seed=1))
    assert params_bytes(a) == params_bytes(b)
    assert params_bytes(a) != params_bytes(c)
    np.testing.assert_array_equal(a.predict(refs[0], TS), b.predict(refs[0], TS))


def test_torch_global_state_restored() -> None:
    refs, tgts = small_data(2, 200)
    prev = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        rng_before = torch.random.get_rng_state().clone()
        model = nn.fit(refs, tgts, TS, dataclasses.replace(SMALL, num_threads=1))
        assert torch.get_num_threads() == 2
        model.predict(refs[0], TS)
        model.fine_tune([], [], epochs=1)
        assert torch.get_num_threads() == 2
        assert not torch.are_deterministic_algorithms_enabled()
        assert torch.is_grad_enabled() and not torch.is_inference_mode_enabled()
        assert torch.equal(torch.random.get_rng_state(), rng_before)
    finally:
        torch.set_num_threads(prev)


def test_state_restored_when_training_raises() -> None:
    prev = torch.get_num_threads()
    with pytest.raises(RuntimeError, match="boom"):
        with nn_train.torch_session(prev + 1):
            assert torch.get_num_threads() == prev + 1 and torch.are_deterministic_algorithms_enabled()
            raise RuntimeError("boom")
    assert torch.get_num_threads() == prev and not torch.are_deterministic_algorithms_enabled()


def _run_python(code: str) -> None:
    """Run ``code`` in a fresh interpreter with the repository on the path; fails on a non-zero exit."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, PYTHONPATH=root)
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=root, timeout=120)


def test_import_has_no_global_side_effects() -> None:
    code = (
        "import torch; n = torch.get_num_threads(); s = torch.random.get_rng_state();"
        "import nnilc_opt.nn;"
        "assert torch.get_num_threads() == n; assert torch.equal(torch.random.get_rng_state(), s);"
        "assert not torch.are_deterministic_algorithms_enabled()"
    )
    _run_python(code)


def test_import_and_linear_seeding_do_not_import_torch_until_a_network_is_used() -> None:
    """``import nnilc_opt.nn``, the workflow, the settings and a linear-part seed run without torch;
    the first training imports it."""
    code = (
        "import sys, numpy as np\n"
        "import nnilc_opt.nn as nn, nnilc_opt.nn.workflow\n"
        "from nnilc_opt.plant import rig_preset\n"
        "s = nn.NNSettings(epochs=1); rig = rig_preset(friction='none')\n"
        "r = 10.0 * np.sin(2 * np.pi * 0.7 * np.arange(500) * rig.ts)\n"
        "u = nn.NNSeeder(rig, None, mode='linear')(r, rig.ts, {})\n"
        "assert u.shape == r.shape and 'torch' not in sys.modules, sorted(m for m in sys.modules if 'torch' in m)\n"
        "nn.fit([r], [np.tanh(np.gradient(r))], rig.ts, s)\n"
        "assert 'torch' in sys.modules\n"
    )
    _run_python(code)


# --------------------------------------------------------------------------- fine-tuning


def test_fit_then_fine_tune_equals_longer_fit(tmp_path) -> None:
    refs, tgts = small_data()
    s2, s5 = dataclasses.replace(SMALL, epochs=2), dataclasses.replace(SMALL, epochs=5)
    base = nn.fit(refs, tgts, TS, s2)
    before = params_bytes(base)
    tuned = base.fine_tune([], [], epochs=3)
    assert params_bytes(base) == before  # the original is unchanged
    assert params_bytes(tuned) == params_bytes(nn.fit(refs, tgts, TS, s5))
    # and the same through a file: optimizer and generator state are saved
    base.save(tmp_path / "m.npz")
    reloaded = nn.TrainedEffortModel.load(tmp_path / "m.npz").fine_tune([], [], epochs=3)
    assert params_bytes(reloaded) == params_bytes(tuned)
    assert tuned.training.epochs_run == 5 and [r.kind for r in tuned.training.runs] == ["fit", "fine_tune"]


def test_fine_tune_on_union_of_old_and_new_data(small_model) -> None:
    new_refs = sines(2, 300, seed_shift=0.2)
    tuned = small_model.fine_tune(new_refs, [friction_map(r) for r in new_refs], epochs=2)
    t = tuned.training
    assert t.n_samples == small_model.training.n_samples + 600
    assert t.n_references == small_model.training.n_references + 2
    assert t.runs[-1].n_new_samples == 600 and t.runs[-1].epochs_completed == 2
    assert t.runs[-1].batches == 2 * int(np.ceil(t.n_samples / SMALL.batch_size))
    np.testing.assert_array_equal(tuned.normalizer.feature_mean, small_model.normalizer.feature_mean)
    with pytest.raises(SignalError, match=r"targets\[1\] has length 299, expected 300"):
        small_model.fine_tune(new_refs, [friction_map(new_refs[0]), np.zeros(299)], epochs=1)
    with pytest.raises(ConfigError, match="time_budget_s must be None or a finite float > 0"):
        small_model.fine_tune([], [], epochs=1, time_budget_s=0.0)
    with pytest.raises(ConfigError, match="epochs must be an int >= 0"):
        small_model.fine_tune([], [], epochs=-1)


def test_fine_tune_stops_at_time_budget(small_model) -> None:
    new_refs = sines(4, 5000, seed_shift=0.1)  # 21,200 rows: ~10 ms per epoch
    tuned = small_model.fine_tune(new_refs, [friction_map(r) for r in new_refs], epochs=10_000, time_budget_s=0.15)
    run = tuned.training.runs[-1]
    assert run.stopped_by_budget and run.epochs_completed < 10_000 and run.batches > 0
    assert tuned.training.epochs_run == small_model.training.epochs_run + run.epochs_completed


# --------------------------------------------------------------------------- files


def test_save_load_round_trip_exact(small_model, tmp_path) -> None:
    path = tmp_path / "model.npz"
    small_model.save(path)
    loaded = nn.TrainedEffortModel.load(path, expected_features=("position", "velocity"))
    r = sines(1, 777, seed_shift=0.3)[0]
    np.testing.assert_array_equal(loaded.predict(r, TS), small_model.predict(r, TS))
    for k, a in small_model.state_dict().items():
        np.testing.assert_array_equal(loaded.state_dict()[k], a)
    assert loaded.settings == small_model.settings and loaded.training == small_model.training
    with np.load(path) as z:
        meta = json.loads(z["meta"].tobytes())
    assert meta["torch_version"] == torch.__version__ and meta["format_version"] == nn.FORMAT_VERSION
    assert meta["architecture"]["layer_sizes"] == [2, 8, 16, 8, 1] and "created_utc" in meta
    assert meta["training"]["n_samples"] == 1200 and meta["training"]["epochs_run"] == 3
    assert not list(tmp_path.glob(".nnilc-model-*"))  # no temporary file left


def _rewrite(src, dst, edit_meta=None, drop=None) -> None:
    with np.load(src) as z:
        members = {k: z[k] for k in z.files}
    meta = json.loads(members.pop("meta").tobytes())
    members.pop("sha256")
    if edit_meta:
        edit_meta(meta)
    if drop:
        members.pop(drop)
    nn_io.write_container(dst, meta, members)


def test_bad_files_raise_model_file_error(small_model, tmp_path) -> None:
    good = tmp_path / "good.npz"
    small_model.save(good)
    raw = good.read_bytes()

    bad = tmp_path / "bad.npz"
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelFileError, match="truncated or corrupt"):
        nn.TrainedEffortModel.load(bad)

    flipped = bytearray(raw)
    flipped[len(raw) // 2] ^= 0xFF
    bad.write_bytes(bytes(flipped))
    with pytest.raises(ModelFileError, match="corrupt"):
        nn.TrainedEffortModel.load(bad)

    bad.write_bytes(b"definitely not a model")
    with pytest.raises(ModelFileError, match="not a readable model file"):
        nn.TrainedEffortModel.load(bad)
    with pytest.raises(ModelFileError, match="does not exist"):
        nn.TrainedEffortModel.load(tmp_path / "missing.npz")

    _rewrite(good, bad, edit_meta=lambda m: m.update(format_version=2))
    with pytest.raises(ModelFileError, match=r"format_version 2 is not supported \(expected 1\)"):
        nn.TrainedEffortModel.load(bad)
    _rewrite(good, bad, edit_meta=lambda m: m.update(format="something.else"))
    with pytest.raises(ModelFileError, match="format 'something.else' is not"):
        nn.TrainedEffortModel.load(bad)
    _rewrite(good, bad, edit_meta=lambda m: m.pop("training"))
    with pytest.raises(ModelFileError, match=r"missing header keys \['training'\]"):
        nn.TrainedEffortModel.load(bad)
    _rewrite(good, bad, drop="adam_v")
    with pytest.raises(ModelFileError, match=r"missing array keys \['adam_v'\]"):
        nn.TrainedEffortModel.load(bad)
    _rewrite(good, bad, edit_meta=lambda m: m["settings"].update(hidden=[8, 16, 9]))
    with pytest.raises(ModelFileError, match="architecture .* disagrees with settings"):
        nn.TrainedEffortModel.load(bad)

    _rewrite(good, bad, edit_meta=lambda m: m.update(architecture=[2, 8]))
    with pytest.raises(ModelFileError, match="invalid model content"):
        nn.TrainedEffortModel.load(bad)
    _rewrite(good, bad, edit_meta=lambda m: m["adam"].pop("step"))
    with pytest.raises(ModelFileError, match="invalid model content .*KeyError.*step"):
        nn.TrainedEffortModel.load(bad)
    with pytest.raises(ConfigError, match="expected_features contains 'pos'"):
        nn.TrainedEffortModel.load(good, expected_features=("pos",))

    with pytest.raises(ModelFileError, match=r"feature set \('position', 'velocity'\) does not match the expected"):
        nn.TrainedEffortModel.load(good, expected_features=("position", "velocity", "acceleration"))

    # a modified payload with a valid zip CRC is caught by the SHA-256 digest
    with np.load(good) as z:
        members = {k: z[k] for k in z.files}
    members["params"] = members["params"] + 1e-3
    with open(bad, "wb") as f:
        np.savez(f, **members)
    with pytest.raises(ModelFileError, match="SHA-256 checksum mismatch"):
        nn.TrainedEffortModel.load(bad)


def test_no_byte_flip_changes_the_model_silently(small_model, tmp_path) -> None:
    good = tmp_path / "good.npz"
    small_model.save(good)
    raw = good.read_bytes()
    r = sines(1, 300)[0]
    expected = small_model.predict(r, TS)
    bad = tmp_path / "bad.npz"
    rng = np.random.default_rng(0)
    for pos in rng.choice(len(raw), size=60, replace=False):
        flipped = bytearray(raw)
        flipped[pos] ^= 0x5A
        bad.write_bytes(bytes(flipped))
        try:
            model = nn.TrainedEffortModel.load(bad)
        except ModelFileError:
            continue
        np.testing.assert_array_equal(model.predict(r, TS), expected)  # only metadata-free bytes changed


def test_file_is_a_plain_npz_without_pickles(small_model, tmp_path) -> None:
    path = tmp_path / "m.model"  # any suffix: the name is kept as given
    small_model.save(path)
    assert path.exists() and zipfile.is_zipfile(path)
    with np.load(path, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


# --------------------------------------------------------------------------- prediction


def test_predict_batch_matches_predict(small_model) -> None:
    batch = np.stack(sines(3, 500, seed_shift=0.05))
    out = small_model.predict_batch(batch, TS)
    assert out.shape == (3, 500) and out.dtype == np.float64
    for j in range(3):
        np.testing.assert_allclose(out[j], small_model.predict(batch[j], TS), rtol=1e-12, atol=1e-14)
    with pytest.raises(SignalError, match=r"references must be 2-D of shape \(B, N\)"):
        small_model.predict_batch(batch[0], TS)
    with pytest.raises(SignalError, match="r: expected finite values"):
        small_model.predict(np.full(10, np.inf), TS)


def test_to_module_agrees_with_predict(small_model) -> None:
    r = sines(1, 400)[0]
    x = nn.reference_features(r, TS, small_model.features)
    z = torch.from_numpy(small_model.normalizer.normalize_features(x))
    with torch.no_grad():
        out = small_model.to_module()(z).numpy()[:, 0]
    np.testing.assert_allclose(
        small_model.normalizer.denormalize_targets(out), small_model.predict(r, TS), rtol=1e-12, atol=1e-14
    )


@pytest.mark.parametrize(
    ("refs", "tgts", "match"),
    [
        ([], [], "at least one trial"),
        ([np.zeros(10)], [], "one entry per reference: got 0 targets for 1"),
        ([np.zeros(10)], [np.zeros(9)], r"targets\[0\] has length 9, expected 10"),
        ([np.zeros(10), np.zeros((2, 2))], [np.zeros(10), np.zeros(4)], r"references\[1\]: expected a 1-D signal"),
        (np.zeros(10), np.zeros(10), "must be a list of 1-D arrays or a 2-D array"),
    ],
)
def test_fit_input_errors(refs, tgts, match) -> None:
    with pytest.raises(SignalError, match=match):
        nn.fit(refs, tgts, TS, SMALL)


def test_fit_rejects_bad_ts_and_settings() -> None:
    refs, tgts = small_data(1, 50)
    with pytest.raises(ParameterError, match="ts must be"):
        nn.fit(refs, tgts, -1.0, SMALL)
    with pytest.raises(ConfigError, match="settings must be an NNSettings"):
        nn.fit(refs, tgts, TS, {"epochs": 3})


# --------------------------------------------------------------------------- accuracy


def test_fits_static_friction_map_within_5_percent() -> None:
    """Paper network, position + velocity inputs, on u_n = 0.3 tanh(v/0.5) + 0.002 v (V).

    8 sines (0.5-2 Hz, 10-30 mm) x 3000 samples, 40 epochs; measured relative
    RMS error about 1 % on the training set and on an unseen sine; asserted <= 5 %.
    """
    refs = sines(8, 3000)
    tgts = [friction_map(r) for r in refs]
    model = nn.fit(refs, tgts, TS, nn.NNSettings(epochs=40))
    rms = np.sqrt(np.mean(np.concatenate(tgts) ** 2))
    assert model.training.final_rmse / rms <= 0.05
    r_new = 22.0 * np.sin(2 * np.pi * 1.1 * np.arange(3000) * TS + 0.4)
    u_new = friction_map(r_new)
    rel = np.sqrt(np.mean((model.predict(r_new, TS) - u_new) ** 2)) / np.sqrt(np.mean(u_new**2))
    assert rel <= 0.05


def test_bench_cases_smoke() -> None:
    cases = bench_cases(n_refs=2, n_samples=300, epochs=2, repeats=1)
    assert [c["name"] for c in cases] == ["train_epoch", "train_2_epochs", "fit_many_4_networks_2_epochs",
                                          "predict_300"]
    for c in cases:
        assert {"name", "n", "median_s", "baseline", "baseline_median_s", "ratio"} <= set(c)
        assert "1 thread" in c["baseline"]
        assert c["median_s"] > 0 and c["baseline_median_s"] > 0


def test_the_torchscript_loop_knows_every_activation_the_settings_accept() -> None:
    """The kernel takes activations as integer codes; a name the settings accept without a code would
    fail only at training time."""
    from nnilc_opt.nn.epoch import ACTIVATION_CODES
    from nnilc_opt.nn.settings import ACTIVATIONS

    assert set(ACTIVATION_CODES) == set(ACTIVATIONS) | {"linear"}
    assert set(nn_train._FUNCTIONS) == set(ACTIVATIONS)
