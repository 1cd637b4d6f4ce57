"""The mini-batch loop of the default trainer, as one TorchScript function.

At 128 rows a step of the paper's 8-16-8 network costs dispatch, not arithmetic: from Python every
operation of the step (four ``addmm``, three ``relu_``, the residual, ``backward``, Adam) pays the
interpreter's call overhead, about 40 % of the step. :func:`batches` is that loop, written once in
Python, and compiled by ``torch.jit.script`` so that the loop and its operations run in TorchScript's
interpreter; the operations themselves are unchanged:

- the forward is ``addmm`` per layer and the layer's activation (``relu_`` in place for ReLU);
- the loss of a batch ``B`` is the MSE :math:`J = \\frac{1}{|B|}\\sum_{k\\in B}(f_\\theta(\\tilde x_k) -
  \\tilde u_k)^2`; its gradient with respect to the network's output, :math:`\\partial J / \\partial f_k =
  \\frac{2}{|B|}(f_k - \\tilde u_k)`, is the seed of autograd's backward pass (``h.backward(seed)``),
  which is what ``mse_loss(h, u).backward()`` computes for that output (``mse_loss_backward``:
  ``2 / numel * (input - target) * 1``), and the residual is kept for the epoch's loss;
- the update is ``torch._fused_adam_``, the kernel that ``torch.optim.Adam(fused=True).step()`` calls
  (after ``torch._foreach_add_(steps, 1)``, as ``step`` does), with the optimizer's own hyperparameters
  and state tensors.

So the weights are bit for bit those of the plain loop with ``nn.functional.linear``, ``mse_loss``,
``zero_grad(set_to_none=True)`` and ``Adam(fused=True).step()`` (tested in ``tests/test_nn.py``, scripted
and not). ``torch.jit.script`` is deprecated in torch 2.x in favour of ``torch.compile``, which on this
loop measured slower (about 25 s to compile, then a slower step); should scripting fail, the same
function runs eagerly (:func:`kernel` with ``scripted=False``), with the same results, slower.
"""

import functools
import warnings
from typing import List

from .train import torch  # the one torch import of the package, with its missing-extra error

__all__ = ["ACTIVATION_CODES", "MASKED_RELU", "activation_codes", "batches", "kernel", "lockstep_batches"]

#: The activation of a layer as the kernel's integer code (TorchScript takes no callables).
ACTIVATION_CODES = {"linear": 0, "relu": 1, "tanh": 2, "sigmoid": 3, "gelu": 4, "silu": 5, "elu": 6, "softplus": 7}


def activation_codes(names) -> List[int]:
    """The codes of :data:`ACTIVATION_CODES` for activation names, one per layer."""
    return [ACTIVATION_CODES[str(a)] for a in names]


def batches(x: torch.Tensor, y: torch.Tensor, res: torch.Tensor, start: int, stop: int, b: int,
            wts: List[torch.Tensor], bs: List[torch.Tensor], acts: List[int], params: List[torch.Tensor],
            grads: List[torch.Tensor], exp_avgs: List[torch.Tensor], exp_avg_sqs: List[torch.Tensor],
            steps: List[torch.Tensor], lr: float, beta1: float, beta2: float, weight_decay: float, eps: float,
            maximize: bool) -> int:
    """Adam steps on the mini-batches ``x[i:i+b]``, ``y[i:i+b]`` for ``i`` in ``range(start, stop, b)``.

    ``wts[k]`` (in, out) and ``bs[k]`` (out,) are layer ``k``'s leaves, ``acts[k]`` its activation code;
    ``params``, ``grads``, ``exp_avgs``, ``exp_avg_sqs``, ``steps`` are the optimizer's tensors, the leaves'
    gradients views into ``grads`` (zeroed before each backward). Each batch's residual
    ``f(x) - y`` (before its step) is written to ``res[i:i+b]``. Returns the number of steps taken.
    """
    n_steps = 0
    for i in range(start, stop, b):
        h = x[i : i + b]
        for k in range(len(wts)):
            h = torch.addmm(bs[k], h, wts[k])
            a = acts[k]
            if a == 1:
                h = torch.relu_(h)
            elif a == 2:
                h = torch.tanh(h)
            elif a == 3:
                h = torch.sigmoid(h)
            elif a == 4:
                h = torch.nn.functional.gelu(h)
            elif a == 5:
                h = torch.nn.functional.silu(h)
            elif a == 6:
                h = torch.nn.functional.elu(h)
            elif a == 7:
                h = torch.nn.functional.softplus(h)
        d = torch.sub(h.detach(), y[i : i + b], out=res[i : i + b])
        for g in grads:
            g.zero_()
        h.backward(d * (2.0 / d.numel()))
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, lr=lr, beta1=beta1, beta2=beta2,
                           weight_decay=weight_decay, eps=eps, amsgrad=False, maximize=maximize)
        n_steps += 1
    return n_steps


#: The code of a lock-step layer that is ReLU for some networks and linear for the others.
MASKED_RELU = 8


def lockstep_batches(xs: torch.Tensor, ys: torch.Tensor, sse: torch.Tensor, start: int, stop: int, b: int,
                     wts: List[torch.Tensor], bs: List[torch.Tensor], acts: List[int], masks: List[torch.Tensor],
                     params: List[torch.Tensor], grads: List[torch.Tensor], exp_avgs: List[torch.Tensor],
                     exp_avg_sqs: List[torch.Tensor], steps: List[torch.Tensor], lr: float, beta1: float,
                     beta2: float, weight_decay: float, eps: float, maximize: bool) -> int:
    """:func:`batches` for ``K`` stacked networks (:class:`~nnilc_opt.nn.lockstep.LockstepStep`).

    ``xs`` (K, n, F), ``ys`` (K, n, 1); layer ``k`` is ``baddbmm(bs[k], h, wts[k])`` with ``wts[k]``
    (K, in, out), ``bs[k]`` (K, 1, out), then ReLU (code 1), nothing (0) or, for :data:`MASKED_RELU`,
    ``where(masks[k], relu(h), h)``. The loss is the sum over the networks of each one's batch MSE,
    back-propagated from ``per.sum()``; each network's batch MSE times the batch's rows is added to
    ``sse`` (K,). Adam as in :func:`batches`. Returns the number of steps taken.
    """
    n_steps = 0
    for i in range(start, stop, b):
        h = xs[:, i : i + b]
        for k in range(len(wts)):
            h = torch.baddbmm(bs[k], h, wts[k])
            a = acts[k]
            if a == 1:
                h = torch.relu_(h)
            elif a == 8:
                h = torch.where(masks[k], torch.relu(h), h)
        yb = ys[:, i : i + b]
        per = (h - yb).square_().mean(dim=[1, 2])
        for g in grads:
            g.zero_()
        per.sum().backward()
        torch._foreach_add_(steps, 1)
        torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], steps, lr=lr, beta1=beta1, beta2=beta2,
                           weight_decay=weight_decay, eps=eps, amsgrad=False, maximize=maximize)
        sse.add_(per.detach(), alpha=yb.shape[1])
        n_steps += 1
    return n_steps


_FUNCTIONS = {"batches": batches, "lockstep_batches": lockstep_batches}


@functools.lru_cache(maxsize=4)
def kernel(scripted: bool = True, name: str = "batches"):
    """:func:`batches` (or the function ``name``, e.g. ``"lockstep_batches"``), compiled by
    ``torch.jit.script`` (its ``DeprecationWarning`` silenced), or the Python function itself for
    ``scripted=False`` or where scripting fails."""
    fn = _FUNCTIONS[name]
    if not scripted:
        return fn
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            return torch.jit.script(fn)
    except Exception:  # pragma: no cover - a torch without TorchScript: same function, eagerly
        return fn
