"""The effort network: a small MLP that predicts the nonlinear part of the converged ILC effort, and
the seeding of new references from it (paper Sec. II-B, Eq. 9, and Sec. V).

.. math::

    u_\\infty = (\\hat G^{-1} - 1) y_d + d = u_l + u_n, \\qquad
    \\hat u_n[k] = f_\\theta\\big(r[k], \\dot r[k]\\big).

The package, by concept (the data flow runs top to bottom):

* :mod:`~nnilc_opt.nn.settings` -- :class:`NNSettings` (architecture, inputs, training), :data:`PAPER_SETTINGS`;
* :mod:`~nnilc_opt.nn.features` -- :func:`reference_features` (the inputs) and :class:`Normalizer`;
* :mod:`~nnilc_opt.nn.data` -- training data: converged ILC efforts and their nonlinear parts;
* :mod:`~nnilc_opt.nn.train` -- the training loop (autograd, ``torch.optim.Adam``); the only torch importer;
* :mod:`~nnilc_opt.nn.epoch` -- its mini-batch loop, one TorchScript function;
* :mod:`~nnilc_opt.nn.lockstep` -- several networks trained together at about the cost of one (:func:`fit_many`);
* :mod:`~nnilc_opt.nn.model` -- :func:`fit`, :func:`fit_many` and :class:`TrainedEffortModel` (predict, assess, fine-tune);
* :mod:`~nnilc_opt.nn.records` -- :class:`TrainingRun`, :class:`TrainingRecord` (the training curve);
* :mod:`~nnilc_opt.nn.domain` -- :class:`TrainingDomain`: where the network was trained (coverage);
* :mod:`~nnilc_opt.nn.io` -- the model file (``.nnilc``: an uncompressed ``.npz`` archive, JSON header + SHA-256);
* :mod:`~nnilc_opt.nn.seeding` -- :class:`LinearPart`, :class:`NNSeeder`, :class:`OnlineNNSeeder`, the seeding rule;
* :mod:`~nnilc_opt.nn.workflow` -- the ``[nn]`` table of a configuration: obtain a network, build the seeders;
* :mod:`~nnilc_opt.nn.table` -- the ``[nn]`` table's keys, declared in the configuration schema;
* :mod:`~nnilc_opt.nn.progress` -- tqdm progress bars (terminal only).

Importing this package does not import torch (nor does seeding without a network's prediction):
torch is imported by :mod:`nnilc_opt.nn.train` when a network is trained, loaded or evaluated, and
without it that raises :class:`~nnilc_opt.errors.MissingExtraError` with one line naming the extra
(``pip install nnilc_opt[nn]``). Benchmarks: :mod:`nnilc_opt.benchmarks.nn`.
"""

from __future__ import annotations

from .data import converged_effort, converged_efforts, split_efforts, train_effort_model, train_effort_models
from .domain import DOMAIN_BINS, TrainingDomain
from .features import Normalizer, reference_features
from .io import FORMAT_NAME, FORMAT_VERSION
from .model import TrainedEffortModel, fit, fit_many, require_torch
from .records import TrainingRecord, TrainingRun
from .seeding import DOMAIN_POLICIES, LinearPart, NNSeeder, OnlineNNSeeder, law_q
from .settings import ACTIVATIONS, ADAM_BETAS, ADAM_EPS, FEATURES, PAPER_SETTINGS, NNSettings

__all__ = [
    "FEATURES",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "NNSettings",
    "Normalizer",
    "TrainingRun",
    "TrainingRecord",
    "TrainedEffortModel",
    "TrainingDomain",
    "DOMAIN_BINS",
    "ACTIVATIONS",
    "ADAM_BETAS",
    "ADAM_EPS",
    "PAPER_SETTINGS",
    "reference_features",
    "fit",
    "fit_many",
    "LinearPart",
    "NNSeeder",
    "OnlineNNSeeder",
    "DOMAIN_POLICIES",
    "law_q",
    "converged_effort",
    "converged_efforts",
    "split_efforts",
    "train_effort_model",
    "train_effort_models",
    "require_torch",
]
