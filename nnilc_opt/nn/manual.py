"""The hand-written training path (``NNSettings.trainer = "manual"``): backward pass and Adam on
preallocated buffers, no autograd, no ``torch.optim``.

Kept because the single-thread comparison in ``nnilc-opt bench`` (case ``nn-train_epoch_manual``)
measures it at least 2x faster per epoch than the default path (:func:`nnilc_opt.nn.train.train_autograd`);
both give the same training curve to rounding (tested). ReLU/linear layers only.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from .settings import ADAM_BETAS, ADAM_EPS
from .train import DTYPE, RunResult, TrainState, layer_views, run_epochs

__all__ = ["Buffers", "loss_gradient", "adam_step", "train_manual"]


class Buffers:
    """Preallocated activations H[l] and back-propagated errors D[l] for one batch size."""

    def __init__(self, batch: int, sizes: Sequence[int]) -> None:
        self.H = [torch.empty(batch, s, dtype=DTYPE) for s in sizes[1:]]
        self.D = [torch.empty(batch, s, dtype=DTYPE) for s in sizes[1:]]


def loss_gradient(
    weights: list[torch.Tensor],
    biases: list[torch.Tensor],
    gweights: list[torch.Tensor],
    gbiases: list[torch.Tensor],
    relu: Sequence[bool],
    xb: torch.Tensor,
    yb: torch.Tensor,
    buf: Buffers,
    sse: torch.Tensor,
) -> None:
    """Gradient of the batch MSE into ``gweights``/``gbiases``; adds the batch SSE to ``sse``.

    Loss ``J = (1/b) sum_k (yhat_k - y_k)^2``.  Back propagation:
    ``D_L = 2 (yhat - y) / b``, ``dJ/dW_l = D_l^T h_{l-1}``,
    ``dJ/db_l = sum_k D_l``, ``D_{l-1} = (D_l W_l) * 1[h_{l-1} > 0]`` for a
    ReLU layer (the ReLU derivative at 0 is taken as 0, as in torch).
    """
    n_layers = len(weights)
    H, D = buf.H, buf.D
    h = xb
    for l in range(n_layers):
        torch.addmm(biases[l], h, weights[l].t(), out=H[l])
        if relu[l]:
            H[l].clamp_min_(0.0)
        h = H[l]
    d = D[-1]
    torch.sub(h, yb, out=d)
    sse.add_(torch.dot(d.view(-1), d.view(-1)))
    d.mul_(2.0 / d.shape[0])
    for l in range(n_layers - 1, -1, -1):
        h_in = xb if l == 0 else H[l - 1]
        torch.mm(D[l].t(), h_in, out=gweights[l])
        torch.sum(D[l], 0, out=gbiases[l])
        if l > 0:
            torch.mm(D[l], weights[l], out=D[l - 1])
            if relu[l - 1]:
                D[l - 1].masked_fill_(H[l - 1] <= 0.0, 0.0)


def adam_step(
    p: torch.Tensor, g: torch.Tensor, m: torch.Tensor, v: torch.Tensor, den: torch.Tensor, step: int, lr: float
) -> None:
    """One Adam update (Kingma & Ba 2015), operation for operation as torch.optim.Adam.

    ``m = b1 m + (1-b1) g``, ``v = b2 v + (1-b2) g^2``,
    ``p -= lr/(1-b1^t) * m / (sqrt(v)/sqrt(1-b2^t) + eps)``.
    """
    b1, b2 = ADAM_BETAS
    m.lerp_(g, 1 - b1)
    v.mul_(b2).addcmul_(g, g, value=1 - b2)
    bias_correction1 = 1 - b1 ** float(step)
    bias_correction2 = 1 - b2 ** float(step)
    torch.sqrt(v, out=den)
    den.div_(bias_correction2**0.5).add_(ADAM_EPS)
    p.addcdiv_(m, den, value=-(lr / bias_correction1))


def train_manual(
    opt: TrainState,
    x: torch.Tensor,
    y: torch.Tensor,
    sizes: Sequence[int],
    relu: Sequence[bool],
    batch_size: int,
    lr: float,
    epochs: int,
    deadline: float | None,
    progress: bool = False,
) -> RunResult:
    """Mini-batch Adam for ``epochs`` epochs with the hand-written gradient and update
    (epochs, shuffling and time budget: :func:`nnilc_opt.nn.train.run_epochs`)."""
    n = x.shape[0]
    weights, biases = layer_views(opt.params, sizes)
    grad = torch.zeros_like(opt.params)
    gweights, gbiases = layer_views(grad, sizes)
    den = torch.empty_like(opt.params)
    bufs: dict[int, Buffers] = {}
    for b in {min(batch_size, n), n % batch_size}:
        if b > 0:
            bufs[b] = Buffers(b, sizes)

    def step(xb: torch.Tensor, yb: torch.Tensor, sse: torch.Tensor) -> None:
        loss_gradient(weights, biases, gweights, gbiases, relu, xb, yb, bufs[xb.shape[0]], sse)
        opt.step += 1
        adam_step(opt.params, grad, opt.m, opt.v, den, opt.step, lr)

    return run_epochs(opt, x, y, batch_size, epochs, deadline, step, "training (manual)", progress)
