"""Moved to :mod:`nnilc_opt.nn.progress` (issue 14); this name only re-exports ``progress_bar``."""

from .nn.progress import progress_bar

__all__ = ["progress_bar"]
