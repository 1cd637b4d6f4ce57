"""Moved to :mod:`nnilc_opt.nn.workflow` (issue 14). This name only re-exports its public API, for
importers not yet updated; import from :mod:`nnilc_opt.nn.workflow`."""

from .nn.workflow import (PRESETS, NNSpec, build_seeders, check_loaded_model, obtain_effort_model, parse_nn,
                          plot_training_curve, train_main, training_references, validate_nn,
                          wide_training_references)

__all__ = ["PRESETS", "wide_training_references", "NNSpec", "parse_nn", "validate_nn", "check_loaded_model",
           "obtain_effort_model", "build_seeders", "train_main", "training_references", "plot_training_curve"]
