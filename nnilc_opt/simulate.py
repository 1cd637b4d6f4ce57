"""Compatibility re-export: the simulator is the package :mod:`nnilc_opt.sim` (import from there)."""

from .sim import DEFAULT_SUBSTEPS  # noqa: F401
from .sim import SUPPORTED_FRICTION  # noqa: F401
from .sim import KernelCacheWarning  # noqa: F401
from .sim import SimOptions  # noqa: F401
from .sim import kernel_cache_dir  # noqa: F401
from .sim import python_reference_trial  # noqa: F401
from .sim import simulate_batch  # noqa: F401
from .sim import simulate_trial  # noqa: F401
