"""Moved to :mod:`nnilc_opt.nn` (issue 14): :mod:`nnilc_opt.nn.seeding` (``LinearPart``, ``NNSeeder``,
``OnlineNNSeeder``, ``law_q``) and :mod:`nnilc_opt.nn.data` (``converged_efforts``, ``split_efforts``,
``train_effort_model``). This name only re-exports them, for importers not yet updated; import from
:mod:`nnilc_opt.nn`."""

from .nn.data import converged_efforts, split_efforts, train_effort_model
from .nn.seeding import DOMAIN_POLICIES, LinearPart, NNSeeder, OnlineNNSeeder, law_q

__all__ = ["LinearPart", "converged_efforts", "split_efforts", "train_effort_model", "NNSeeder", "OnlineNNSeeder",
           "law_q", "DOMAIN_POLICIES"]
