"""The training loop, and every other use of torch in the package (the only torch importer).

Parameters live in one flat float64 vector, layer by layer (``W_1`` (out x in, row-major), ``b_1``,
``W_2``, ...), which is also the model file's layout. :func:`train_autograd` is the trainer
(autograd and ``torch.optim.Adam``; its mini-batch loop is the TorchScript function of
:mod:`nnilc_opt.nn.epoch`); :mod:`nnilc_opt.nn.lockstep` trains several networks at once. Every
function that runs torch is called inside :func:`torch_session` (fixed threads, deterministic
algorithms, no autograd except inside the training loop), which restores the caller's state.

Importing this module imports torch; without torch it raises
:class:`~nnilc_opt.errors.MissingExtraError` with a one-line message naming the extra.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import MissingExtraError
from .settings import ADAM_BETAS, ADAM_EPS, NNSettings, n_params

try:
    import torch
except ImportError as _exc:  # torch is the optional extra ``nn``
    raise MissingExtraError("the effort network (nnilc_opt.nn) needs torch, which is not installed: "
                            "pip install nnilc_opt[nn]") from _exc

__all__ = ["DTYPE", "CHUNK", "activation_function", "torch_session", "param_shapes", "n_params", "layer_views",
           "init_params", "forward", "TrainState", "RunResult", "new_state", "state_from_arrays", "run_epochs",
           "AutogradStep", "adam_stepper", "adam_kernel_args", "train_autograd", "DEADLINE_BATCHES",
           "run", "predict_rows", "to_module", "torch_version"]

DTYPE = torch.float64
#: Rows per forward chunk outside training: keeps activations in cache for long inputs.
CHUNK = 8192

_FUNCTIONS: dict[str, Any] = {
    "relu": torch.relu,
    "tanh": torch.tanh,
    "sigmoid": torch.sigmoid,
    "gelu": torch.nn.functional.gelu,
    "silu": torch.nn.functional.silu,
    "elu": torch.nn.functional.elu,
    "softplus": torch.nn.functional.softplus,
}
_MODULES: dict[str, Any] = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh, "sigmoid": torch.nn.Sigmoid,
                            "gelu": torch.nn.GELU, "silu": torch.nn.SiLU, "elu": torch.nn.ELU,
                            "softplus": torch.nn.Softplus}


def activation_function(name: str) -> Any:
    """The torch function of a hidden-layer activation of :data:`nnilc_opt.nn.settings.ACTIVATIONS`."""
    return _FUNCTIONS[name]


def torch_version() -> str:
    """The installed torch version (recorded in the model file)."""
    return str(torch.__version__)


@contextlib.contextmanager
def torch_session(num_threads: int) -> Iterator[None]:
    """Fixed threads, deterministic algorithms, no autograd (the autograd trainer re-enables it
    locally); the caller's state is restored on exit, also on an exception."""
    prev_threads = torch.get_num_threads()
    prev_det = torch.are_deterministic_algorithms_enabled()
    prev_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    try:
        if prev_threads != num_threads:
            torch.set_num_threads(num_threads)
        torch.use_deterministic_algorithms(True)
        with torch.no_grad():
            yield
    finally:
        torch.use_deterministic_algorithms(prev_det, warn_only=prev_warn)
        if torch.get_num_threads() != prev_threads:
            torch.set_num_threads(prev_threads)


def param_shapes(sizes: Sequence[int]) -> list[tuple[int, ...]]:
    """Shapes ``(out, in)``, ``(out,)`` of every layer's weight and bias, in the flat vector's order."""
    shapes: list[tuple[int, ...]] = []
    for n_in, n_out in zip(sizes[:-1], sizes[1:]):
        shapes += [(n_out, n_in), (n_out,)]
    return shapes


def layer_views(flat: torch.Tensor, sizes: Sequence[int]) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Weight (out, in) and bias (out,) views into one flat parameter vector."""
    views, off = [], 0
    for s in param_shapes(sizes):
        k = math.prod(s)
        views.append(flat[off : off + k].view(s))
        off += k
    return views[0::2], views[1::2]


def init_params(sizes: Sequence[int], gen: torch.Generator) -> torch.Tensor:
    """Glorot-uniform weights and zero biases (Keras Dense defaults), drawn from ``gen``."""
    flat = torch.zeros(n_params(sizes), dtype=DTYPE)
    weights, _ = layer_views(flat, sizes)
    for w in weights:
        torch.nn.init.xavier_uniform_(w, generator=gen)
    return flat


def _act_names(acts: Sequence[bool | str]) -> tuple[str, ...]:
    """Activation names from names or ReLU flags (True = "relu", False = "linear")."""
    return tuple(("relu" if a else "linear") if isinstance(a, (bool, np.bool_)) else str(a) for a in acts)


def forward(flat: torch.Tensor, sizes: Sequence[int], acts: Sequence[bool | str], x: torch.Tensor) -> torch.Tensor:
    """Network output, shape (n, 1): ``h_l = act_l(h_{l-1} W_l^T + b_l)``, in row chunks.

    ``acts``: one activation name per layer (or ReLU flags); differentiable in ``flat``.
    """
    weights, biases = layer_views(flat, sizes)
    names = _act_names(acts)
    if flat.requires_grad and torch.is_grad_enabled():
        h = x
        for w, b, a in zip(weights, biases, names):
            h = torch.addmm(b, h, w.t())
            if a != "linear":
                h = _FUNCTIONS[a](h)
        return h
    out = torch.empty(x.shape[0], 1, dtype=DTYPE)
    for i in range(0, x.shape[0], CHUNK):
        h = x[i : i + CHUNK]
        for w, b, a in zip(weights, biases, names):
            h = torch.addmm(b, h, w.t())
            if a == "relu":
                h.clamp_min_(0.0)
            elif a != "linear":
                h = _FUNCTIONS[a](h)
        out[i : i + CHUNK] = h
    return out


@dataclass
class TrainState:
    """Mutable training state: parameters, Adam moments (same flat layout), step count, generator."""

    params: torch.Tensor
    m: torch.Tensor
    v: torch.Tensor
    step: int
    gen: torch.Generator

    def clone(self) -> TrainState:
        """An independent copy (a fine-tune trains the copy; the model keeps its own state)."""
        gen = torch.Generator()
        gen.set_state(self.gen.get_state())
        return TrainState(self.params.clone(), self.m.clone(), self.v.clone(), self.step, gen)

    def arrays(self) -> dict[str, np.ndarray]:
        """``params``, ``adam_m``, ``adam_v`` (float64) and ``generator_state`` (uint8) for the model file."""
        return {"params": self.params.numpy(), "adam_m": self.m.numpy(), "adam_v": self.v.numpy(),
                "generator_state": self.gen.get_state().numpy()}


def new_state(sizes: Sequence[int], seed: int) -> TrainState:
    """Glorot-uniform weights, zero biases and zero moments from ``torch.Generator().manual_seed(seed)``;
    the same generator then draws every epoch's permutation."""
    gen = torch.Generator()
    gen.manual_seed(seed)
    params = init_params(sizes, gen)
    return TrainState(params, torch.zeros_like(params), torch.zeros_like(params), 0, gen)


def state_from_arrays(params: np.ndarray, m: np.ndarray, v: np.ndarray, step: int,
                      generator_state: np.ndarray) -> TrainState:
    """The inverse of :meth:`TrainState.arrays` (copies the arrays)."""
    gen = torch.Generator()
    gen.set_state(torch.from_numpy(np.asarray(generator_state).astype(np.uint8)))
    return TrainState(torch.from_numpy(np.array(params, dtype=np.float64)), torch.from_numpy(np.array(m, dtype=np.float64)),
                      torch.from_numpy(np.array(v, dtype=np.float64)), int(step), gen)


@dataclass
class RunResult:
    """What one training run did (see :class:`nnilc_opt.nn.records.TrainingRun`)."""

    epochs_completed: int
    batches: int
    stopped_by_budget: bool
    epoch_loss: float | None
    loss_curve: tuple = ()


def progress_bar(total: int, desc: str, enabled: bool) -> Any:
    """A tqdm bar over epochs (see :func:`nnilc_opt.nn.progress.progress_bar`)."""
    from .progress import progress_bar as bar

    return bar(total, desc, enabled, unit="epoch")


#: Mini-batches per kernel call when a deadline is given (the clock is read between calls).
DEADLINE_BATCHES = 8


def run_epochs(
    state: TrainState,
    x: torch.Tensor,
    y: torch.Tensor,
    batch_size: int,
    epochs: int,
    deadline: float | None,
    step: AutogradStep,
    desc: str,
    progress: bool = False,
) -> RunResult:
    """The epoch loop of the trainer; ``step.batches(xs, ys, res, start, stop, batch_size)`` takes the
    Adam steps on the mini-batches starting in ``[start, stop)`` and writes their residuals (before each step) to
    ``res``.

    Every epoch draws one permutation from ``state.gen`` (``torch.randperm``), gathers the shuffled
    rows once into preallocated buffers (``index_select(out=)``) and takes mini-batches as
    contiguous slices, the last partial batch kept. The epoch's loss is the mean squared residual
    over its rows (each row's residual before its batch's step, as Keras reports it), read once per
    epoch. With a ``deadline`` (a ``time.perf_counter`` value) the batches run
    :data:`DEADLINE_BATCHES` at a time and training stops before the first group that would start
    at or after it.
    """
    n = x.shape[0]
    xs, ys, res = torch.empty_like(x), torch.empty_like(y), torch.empty_like(y)
    span = max(n, 1) if deadline is None else DEADLINE_BATCHES * batch_size
    epochs_done, batches, stopped, epoch_loss, curve = 0, 0, False, None, []
    bar = progress_bar(epochs, desc, progress)
    try:
        for _ in range(epochs):
            perm = torch.randperm(n, generator=state.gen)
            torch.index_select(x, 0, perm, out=xs)
            torch.index_select(y, 0, perm, out=ys)
            rows = 0
            for i in range(0, n, span):
                if deadline is not None and time.perf_counter() >= deadline:
                    stopped = True
                    break
                rows = min(i + span, n)
                batches += step.batches(xs, ys, res, i, rows, batch_size)
            if rows:
                r = res[:rows].view(-1)
                epoch_loss = float(torch.dot(r, r)) / rows
            if stopped:
                break
            epochs_done += 1
            curve.append(epoch_loss)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{epoch_loss:.4g}")
    finally:
        if bar is not None:
            bar.close()
    return RunResult(epochs_done, batches, stopped, epoch_loss, tuple(curve))


def _fused_adam(param: torch.Tensor, state: TrainState, lr: float) -> torch.optim.Adam:
    """``torch.optim.Adam`` on one flat leaf, fused CPU kernel where this torch has it, its state
    (step, moments) set from ``state``: the moments are ``state.m``/``state.v`` themselves, updated in place."""
    try:
        adam = torch.optim.Adam([param], lr=lr, betas=ADAM_BETAS, eps=ADAM_EPS, fused=True)
    except (RuntimeError, TypeError, ValueError):  # pragma: no cover - older torch without fused CPU Adam
        adam = torch.optim.Adam([param], lr=lr, betas=ADAM_BETAS, eps=ADAM_EPS, foreach=False)
    adam.state[param] = {"step": torch.tensor(float(state.step), dtype=torch.float32),
                         "exp_avg": state.m, "exp_avg_sq": state.v}
    return adam


def adam_stepper(adam: torch.optim.Adam) -> Callable[[], None]:
    """``adam.step()`` as ``torch.optim.adam.adam``, the functional form that ``step`` itself calls,
    with the optimizer's own hyperparameters, parameter, gradient and state tensors (fixed for the
    whole run), so the same arithmetic, bit for bit (tested). What it leaves out is ``step``'s
    per-call bookkeeping (hooks, profiler range, re-gathering the state), about 25 us of a 200 us
    step on the paper's network.
    """
    from torch.optim.adam import adam as adam_fn

    (group,) = adam.param_groups
    params = list(group["params"])
    state = [adam.state[p] for p in params]
    grads = [p.grad for p in params]
    if any(g is None for g in grads):
        raise RuntimeError("adam_stepper: every parameter needs its (fixed) gradient buffer")
    beta1, beta2 = group["betas"]
    args = (params, grads, [s["exp_avg"] for s in state], [s["exp_avg_sq"] for s in state], [],
            [s["step"] for s in state])
    kw = dict(amsgrad=group["amsgrad"], has_complex=False, beta1=beta1, beta2=beta2, lr=group["lr"],
              weight_decay=group["weight_decay"], eps=group["eps"], maximize=group["maximize"],
              foreach=group["foreach"], capturable=group["capturable"], differentiable=group["differentiable"],
              fused=group["fused"], grad_scale=None, found_inf=None,
              decoupled_weight_decay=group["decoupled_weight_decay"])

    def step() -> None:
        adam_fn(*args, **kw)

    return step


class AutogradStep:
    """The default path's training step: forward, autograd backward, ``torch.optim.Adam``.

    Loss of a batch ``B``:
    :math:`J = \\frac{1}{|B|} \\sum_{k \\in B} (f_\\theta(\\tilde x_k) - \\tilde u_k)^2`, Adam
    (Kingma & Ba 2015) with torch's defaults (:data:`~nnilc_opt.nn.settings.ADAM_BETAS`, ``eps``).

    Few operations per step, because at 128 rows a step costs dispatch overhead, not arithmetic:
    all parameters are one leaf tensor ``theta`` updated by one fused Adam kernel; the layers'
    weights and biases are *leaves sharing its storage* (``W_l^T`` as a transposed view, so the
    forward is one ``addmm`` per layer and no transpose node), whose ``.grad`` are views into one
    flat gradient buffer, so autograd accumulates straight into the gradient Adam reads, and
    zeroing it is one ``zero_``. Same arithmetic, operation for operation, as separate leaves with
    ``zero_grad(set_to_none=True)`` and ``Adam(fused=True)`` (tested bit for bit); the Adam moments
    are ``state.m``/``state.v`` themselves and :meth:`finish` writes the weights and step count
    back, so a later fine-tune continues exactly.

    :meth:`batches` runs many steps in the TorchScript loop of :mod:`nnilc_opt.nn.epoch` (the
    trainer's path); :meth:`__call__` is one step from Python, the same arithmetic, and its phases
    :meth:`loss`, :meth:`backward`, :meth:`update` are what
    :func:`nnilc_opt.benchmarks.nn.step_breakdown` times.
    """

    def __init__(self, state: TrainState, sizes: Sequence[int], acts: Sequence[str], lr: float,
                 scripted: bool = True) -> None:
        from .epoch import activation_codes, kernel

        self.state = state
        self.theta = state.params.clone().requires_grad_(True)
        self.grad = torch.zeros_like(self.theta)
        self.theta.grad = self.grad
        weights, biases = layer_views(self.theta.detach(), sizes)
        gweights, gbiases = layer_views(self.grad, sizes)
        self.layers = []
        names = _act_names(acts)
        for w, b, gw, gb, a in zip(weights, biases, gweights, gbiases, names):
            wt = w.t().requires_grad_(True)
            wt.grad = gw.t()
            b.requires_grad_(True)
            b.grad = gb
            self.layers.append((wt, b, None if a == "linear" else torch.relu_ if a == "relu" else _FUNCTIONS[a]))
        self.adam = _fused_adam(self.theta, state, lr)
        self._adam_step = adam_stepper(self.adam)
        self._kernel = kernel(scripted) if _kernel_runs(self.adam.param_groups[0]) else None
        self._kernel_args = ([wt for wt, _, _ in self.layers], [b for _, b, _ in self.layers], activation_codes(names),
                             *adam_kernel_args(self.adam))

    def output(self, xb: torch.Tensor) -> torch.Tensor:
        """The network's output on ``xb``, differentiable in the leaves (needs grad mode)."""
        h = xb
        for wt, b, f in self.layers:
            h = torch.addmm(b, h, wt)
            if f is not None:
                h = f(h)
        return h

    def loss(self, xb: torch.Tensor, yb: torch.Tensor) -> torch.Tensor:
        """Forward pass and batch MSE (needs grad mode)."""
        return torch.nn.functional.mse_loss(self.output(xb), yb)

    def backward(self, loss: torch.Tensor) -> None:
        """Zero the flat gradient, back-propagate ``loss`` into it."""
        self.grad.zero_()
        loss.backward()

    def update(self) -> None:
        """One ``torch.optim.Adam`` step on ``theta`` (through :func:`adam_stepper`)."""
        self._adam_step()

    def __call__(self, xb: torch.Tensor, yb: torch.Tensor, res: torch.Tensor) -> None:
        """One step from Python on ``xb``, ``yb``, as the kernel takes it (the MSE's output gradient
        ``2 (f - u) / |B|`` seeds the backward pass); writes the residual (before the step) to ``res``."""
        h = self.output(xb)
        d = torch.sub(h.detach(), yb, out=res)
        self.grad.zero_()
        h.backward(d * (2.0 / d.numel()))
        self.update()

    def batches(self, xs: torch.Tensor, ys: torch.Tensor, res: torch.Tensor, start: int, stop: int, b: int) -> int:
        """Adam steps on the mini-batches ``xs[i:i+b]``, ``ys[i:i+b]`` for ``i`` in ``range(start, stop, b)``,
        in the TorchScript loop; each batch's residual (before its step) goes to ``res[i:i+b]``."""
        if self._kernel is None:  # pragma: no cover - an optimizer the kernel does not reproduce
            for i in range(start, stop, b):
                self(xs[i : i + b], ys[i : i + b], res[i : i + b])
            return len(range(start, stop, b))
        with torch.jit.optimized_execution(False):
            return int(self._kernel(xs, ys, res, start, stop, b, *self._kernel_args))

    def finish(self, batches: int) -> None:
        """Write the trained weights and the step count back into ``state``."""
        self.state.params.copy_(self.theta.detach())
        self.state.step += batches


def adam_kernel_args(adam: torch.optim.Adam) -> tuple:
    """The optimizer's part of the arguments of the TorchScript loops (:mod:`nnilc_opt.nn.epoch`): its
    parameters, gradients, moments and step counts, then ``lr``, ``beta1``, ``beta2``, ``weight_decay``,
    ``eps`` and ``maximize`` of its one group."""
    (group,) = adam.param_groups
    params = list(group["params"])
    state = [adam.state[p] for p in params]
    return (params, [p.grad for p in params], [st["exp_avg"] for st in state], [st["exp_avg_sq"] for st in state],
            [st["step"] for st in state], float(group["lr"]), float(group["betas"][0]), float(group["betas"][1]),
            float(group["weight_decay"]), float(group["eps"]), bool(group["maximize"]))


def _kernel_runs(group: dict) -> bool:
    """Whether :func:`nnilc_opt.nn.epoch.batches` is this Adam group's ``step()``: fused, no AMSGrad,
    no decoupled weight decay, not differentiable, a float learning rate."""
    return (bool(group.get("fused")) and not group["amsgrad"] and not group.get("decoupled_weight_decay", False)
            and not group["differentiable"] and isinstance(group["lr"], float))


def train_autograd(
    state: TrainState,
    x: torch.Tensor,
    y: torch.Tensor,
    sizes: Sequence[int],
    acts: Sequence[str],
    batch_size: int,
    lr: float,
    epochs: int,
    deadline: float | None,
    progress: bool = False,
) -> RunResult:
    """Mini-batch training with torch autograd and ``torch.optim.Adam`` (the default path): the
    epochs of :func:`run_epochs` with the steps of :class:`AutogradStep` (its TorchScript loop)."""
    step = AutogradStep(state, sizes, acts, lr)
    with torch.enable_grad():
        res = run_epochs(state, x, y, batch_size, epochs, deadline, step, "training", progress)
    step.finish(res.batches)
    return res


def run(state: TrainState, x: np.ndarray, y: np.ndarray, settings: NNSettings, epochs: int, deadline: float | None,
        progress: bool = False) -> tuple[RunResult, float]:
    """Train ``state`` on normalized rows ``x`` (n, F), ``y`` (n,) with :func:`train_autograd`; returns the
    run and the final loss, the mean squared error over all rows after training (no autograd)."""
    sizes, acts = settings.layer_sizes(), settings.activations
    xt = torch.from_numpy(np.ascontiguousarray(x))
    yt = torch.from_numpy(np.ascontiguousarray(y).reshape(-1, 1))
    with torch_session(settings.num_threads):
        res = train_autograd(state, xt, yt, sizes, acts, settings.batch_size, settings.learning_rate, epochs,
                             deadline, progress)
        final_loss = mean_squared_error(state, sizes, acts, xt, yt)
    return res, final_loss


def mean_squared_error(state: TrainState, sizes: Sequence[int], acts: Sequence[str], x: torch.Tensor,
                       y: torch.Tensor) -> float:
    """MSE of the network ``state`` over all normalized rows (``x`` (n, F), ``y`` (n, 1)): a run's final loss."""
    resid = forward(state.params, sizes, acts, x) - y
    return float(torch.dot(resid.view(-1), resid.view(-1))) / x.shape[0]


def predict_rows(state: TrainState, settings: NNSettings, z: np.ndarray) -> np.ndarray:
    """Network output (n,) for normalized inputs ``z`` (n, F), in normalized target units."""
    z = np.ascontiguousarray(z, dtype=np.float64)
    with torch_session(settings.num_threads), torch.inference_mode():
        out = forward(state.params, settings.layer_sizes(), settings.activations, torch.from_numpy(z))
        return out.numpy()[:, 0]


def to_module(state: TrainState, settings: NNSettings) -> torch.nn.Sequential:
    """An equivalent ``torch.nn.Sequential`` (float64) acting on normalized inputs."""
    layers: list[torch.nn.Module] = []
    weights, biases = layer_views(state.params, settings.layer_sizes())
    for w, b, act in zip(weights, biases, settings.activations):
        lin = torch.nn.Linear(w.shape[1], w.shape[0], dtype=DTYPE)
        with torch.no_grad():
            lin.weight.copy_(w)
            lin.bias.copy_(b)
        layers.append(lin)
        if act != "linear":
            layers.append(_MODULES[act]())
    return torch.nn.Sequential(*layers)
