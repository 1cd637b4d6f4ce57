"""Several effort networks trained in lock-step on one thread (:func:`nnilc_opt.nn.fit_many`).

A mini-batch step of the paper's 8-16-8 network on 128 rows costs dispatch overhead, not arithmetic
(about 200 us per step on the 2-core reference machine, of which the arithmetic is a few percent), so
``K`` networks that share the hidden sizes, the batch size, the learning rate and the epochs are
trained together at about the cost of one: every layer of all ``K`` is one ``torch.baddbmm`` on
stacked weights, one backward pass serves them all, and one fused ``torch.optim.Adam`` step
updates the stacked parameters. The mini-batch loop runs as one TorchScript function
(:func:`nnilc_opt.nn.epoch.lockstep_batches`), the same operations as one step from Python
(:meth:`LockstepStep.__call__`), bit for bit (tested).

Each network follows :func:`~nnilc_opt.nn.fit`'s algorithm exactly: its own Glorot initialization
and its own permutation per epoch, both from ``torch.Generator().manual_seed(settings.seed)``; its
loss is its own batch mean (the summed loss's gradient with respect to network ``k`` is network
``k``'s gradient alone); Adam is elementwise. Networks with fewer inputs are padded with zero input
columns, whose weights get zero gradients and so stay exactly zero. Only the order of the
floating-point operations differs (batched matrix products), so the weights equal ``fit``'s to
rounding after a step and drift apart chaotically over many epochs, like a run on another BLAS:
the trained networks are as good, not bit-identical (tested both ways in ``tests/test_nn.py``).
"""

from __future__ import annotations

from collections.abc import Sequence

from .epoch import MASKED_RELU, kernel
from .settings import NNSettings
from .train import (DTYPE, RunResult, TrainState, _fused_adam, _kernel_runs, adam_kernel_args, adam_stepper,
                    layer_views, mean_squared_error, progress_bar, torch, torch_session)

__all__ = ["check_group", "train_lockstep"]


def check_group(settings: Sequence[NNSettings]) -> None:
    """Raise :class:`~nnilc_opt.errors.ParameterError` unless ``settings`` can train in lock-step:
    at least one; the same hidden sizes, epochs, batch size, learning rate and threads; hidden
    activations ``relu`` or ``linear``."""
    from ..errors import ParameterError

    if not settings:
        raise ParameterError("fit_many: settings: expected at least one NNSettings, got none")
    first = settings[0]
    for i, s in enumerate(settings):
        if not isinstance(s, NNSettings):
            raise ParameterError(f"fit_many: settings[{i}]: expected an NNSettings, got {type(s).__name__}")
        for name in ("hidden", "epochs", "batch_size", "learning_rate", "num_threads"):
            if getattr(s, name) != getattr(first, name):
                raise ParameterError(f"fit_many: settings[{i}].{name}: expected {getattr(first, name)!r} "
                                     f"(the same as settings[0] for lock-step training), got {getattr(s, name)!r}")
        bad = [a for a in s.activations[:-1] if a not in ("relu", "linear")]
        if bad:
            raise ParameterError(f"fit_many: settings[{i}].activations: expected 'relu' or 'linear' hidden layers "
                                 f"for lock-step training, got {bad[0]!r}")


def _masked_relu(mask):
    """``h -> where(mask, relu(h), h)``: ReLU for the networks of ``mask`` (K, 1, 1), identity for the others."""
    def f(h):
        return torch.where(mask, torch.relu(h), h)

    return f


class LockstepStep:
    """One Adam step of ``K`` stacked networks (the lock-step form of :class:`~nnilc_opt.nn.train.AutogradStep`).

    Layer ``l`` of all networks is ``W_l`` (K, out, in) and ``b_l`` (K, 1, out), leaves sharing the
    storage of one flat vector ``theta`` whose gradient is one flat buffer, updated by one fused Adam.
    Network ``k``'s loss is its batch mean :math:`J_k = \\frac{1}{|B|}\\sum_{i\\in B}(f_k(\\tilde x_{k,i}) - \\tilde u_i)^2`;
    the step minimizes :math:`\\sum_k J_k`, whose gradient in network ``k``'s weights is :math:`\\nabla J_k`.
    A hidden layer that is ReLU for some networks and linear for others is ``where(relu_k, relu(h), h)``.
    """

    def __init__(self, states: Sequence[TrainState], sizes: Sequence[Sequence[int]], acts: Sequence[Sequence[str]],
                 lr: float, scripted: bool = True) -> None:
        self.states, self.sizes = list(states), [tuple(s) for s in sizes]
        K, d_max = len(states), max(s[0] for s in sizes)
        shapes = [(K, n_out, d_max if j == 0 else n_in) for j, (n_in, n_out) in
                  enumerate(zip(self.sizes[0][:-1], self.sizes[0][1:]))]
        total = sum(K * (o * i + o) for _, o, i in shapes)
        self.theta = torch.zeros(total, dtype=DTYPE)
        self.m, self.v = torch.zeros_like(self.theta), torch.zeros_like(self.theta)
        self.grad = torch.zeros_like(self.theta)
        self.theta.grad = self.grad
        self._views = []  # per layer: (W, b) views of theta, m, v, grad
        off = 0
        for K_, o, i in shapes:
            views = []
            for buf in (self.theta, self.m, self.v, self.grad):
                w = buf[off: off + K_ * o * i].view(K_, o, i)
                b = buf[off + K_ * o * i: off + K_ * (o * i + o)].view(K_, 1, o)
                views.append((w, b))
            self._views.append(views)
            off += K_ * (o * i + o)
        for k, st in enumerate(self.states):
            for src, dst in ((st.params, 0), (st.m, 1), (st.v, 2)):
                ws, bs = layer_views(src, self.sizes[k])
                for j, (w, b) in enumerate(zip(ws, bs)):
                    W, B = self._views[j][dst]
                    W[k, :, : w.shape[1]] = w
                    B[k, 0] = b
        self.layers, codes, masks = [], [], []
        for j, views in enumerate(self._views):
            (W, B), _, _, (gW, gB) = views
            wt = W.detach().transpose(1, 2).requires_grad_(True)
            wt.grad = gW.transpose(1, 2)
            b = B.detach().requires_grad_(True)
            b.grad = gB
            names = {a[j] for a in acts}
            mask = torch.zeros(0, dtype=torch.bool)
            if names == {"linear"}:
                f, code = None, 0
            elif names == {"relu"}:
                f, code = torch.relu_, 1
            else:
                # where(), not maximum(h, 0 or -inf): at h = 0 (a row whose inputs are all dead meets a zero
                # bias, e.g. at the first step) maximum splits the gradient in half, ReLU passes none
                mask = torch.tensor([a[j] == "relu" for a in acts]).view(K, 1, 1)
                f, code = _masked_relu(mask), MASKED_RELU
            self.layers.append((wt, b, f))
            codes.append(code)
            masks.append(mask)
        steps = {st.step for st in self.states}
        if len(steps) != 1:
            from ..errors import ParameterError

            raise ParameterError(f"fit_many: the networks' Adam step counts differ ({sorted(steps)})")
        self.adam = _fused_adam(self.theta, TrainState(self.theta, self.m, self.v, steps.pop(), self.states[0].gen), lr)
        self._adam_step = adam_stepper(self.adam)
        self._kernel = kernel(scripted, "lockstep_batches") if _kernel_runs(self.adam.param_groups[0]) else None
        self._kernel_args = ([wt for wt, _, _ in self.layers], [b for _, b, _ in self.layers], codes, masks,
                             *adam_kernel_args(self.adam))

    def __call__(self, xb: torch.Tensor, yb: torch.Tensor, sse: torch.Tensor) -> None:
        h = xb
        for wt, b, f in self.layers:
            h = torch.baddbmm(b, h, wt)
            if f is not None:
                h = f(h)
        per = (h - yb).square_().mean(dim=(1, 2))
        self.grad.zero_()
        per.sum().backward()
        self._adam_step()
        sse.add_(per.detach(), alpha=xb.shape[1])

    def batches(self, xs: torch.Tensor, ys: torch.Tensor, sse: torch.Tensor, start: int, stop: int, b: int) -> int:
        """The steps on the mini-batches ``xs[:, i:i+b]``, ``ys[:, i:i+b]`` for ``i`` in ``range(start, stop, b)``,
        in the TorchScript loop of :func:`nnilc_opt.nn.epoch.lockstep_batches` (the same operations as
        :meth:`__call__`); adds each network's squared errors to ``sse``."""
        if self._kernel is None:  # pragma: no cover - an optimizer the kernel does not reproduce
            for i in range(start, stop, b):
                self(xs[:, i : i + b], ys[:, i : i + b], sse)
            return len(range(start, stop, b))
        with torch.jit.optimized_execution(False):
            return int(self._kernel(xs, ys, sse, start, stop, b, *self._kernel_args))

    def finish(self, batches: int) -> None:
        """Write each network's weights and Adam moments back into its state; add the step count."""
        for k, st in enumerate(self.states):
            for dst, src in ((st.params, 0), (st.m, 1), (st.v, 2)):
                ws, bs = layer_views(dst, self.sizes[k])
                for j, (w, b) in enumerate(zip(ws, bs)):
                    W, B = self._views[j][src]
                    w.copy_(W[k, :, : w.shape[1]].detach())
                    b.copy_(B[k, 0].detach())
            st.step += batches


def train_lockstep(states: Sequence[TrainState], xs: Sequence, ys: Sequence, settings: Sequence[NNSettings],
                   progress: bool = False) -> list[tuple[RunResult, float]]:
    """Train ``states`` (one per network) on normalized rows ``xs[k]`` (n, F_k), ``ys[k]`` (n,), all with
    the same ``n``; returns ``(run, final_loss)`` per network, as :func:`nnilc_opt.nn.train.run` does.

    Each epoch draws network ``k``'s permutation from ``states[k].gen`` and gathers its shuffled rows
    into its slice of one stacked buffer (K, n, F_max); mini-batches are contiguous slices of it.
    """
    import numpy as np

    from ..errors import ParameterError

    K = len(states)
    n = xs[0].shape[0]
    for k in range(K):
        if xs[k].shape[0] != n or ys[k].shape[0] != n:
            raise ParameterError(f"fit_many: network {k} has {xs[k].shape[0]} training rows, network 0 has {n}: "
                                 "lock-step training needs the same rows for every network")
    s0 = settings[0]
    sizes = [s.layer_sizes() for s in settings]
    acts = [s.activations for s in settings]
    f_max = max(sz[0] for sz in sizes)
    xt = [torch.from_numpy(np.ascontiguousarray(x)) for x in xs]
    yt = [torch.from_numpy(np.ascontiguousarray(y).reshape(-1, 1)) for y in ys]
    XS = torch.zeros((K, n, f_max), dtype=DTYPE)
    YS = torch.empty((K, n, 1), dtype=DTYPE)
    b = s0.batch_size
    batches, curves, epoch_loss = 0, [[] for _ in range(K)], None
    with torch_session(s0.num_threads):
        step = LockstepStep(states, sizes, acts, s0.learning_rate)
        sse = torch.zeros(K, dtype=DTYPE)
        bar = progress_bar(s0.epochs, f"training {K} networks", progress)
        try:
            with torch.enable_grad():
                for _ in range(s0.epochs):
                    for k, st in enumerate(states):
                        perm = torch.randperm(n, generator=st.gen)
                        XS[k, :, : xt[k].shape[1]] = xt[k].index_select(0, perm)
                        torch.index_select(yt[k], 0, perm, out=YS[k])
                    sse.zero_()
                    batches += step.batches(XS, YS, sse, 0, n, b)
                    epoch_loss = (sse / n).tolist()
                    for k in range(K):
                        curves[k].append(epoch_loss[k])
                    if bar is not None:
                        bar.update(1)
        finally:
            if bar is not None:
                bar.close()
        step.finish(batches)
        out = []
        for k, st in enumerate(states):
            final = mean_squared_error(st, sizes[k], acts[k], xt[k], yt[k])
            out.append((RunResult(s0.epochs, batches, False, None if epoch_loss is None else epoch_loss[k],
                                  tuple(curves[k])), final))
    return out
