"""ILC laws: one small frozen type each, ``prepare(model, N)`` and ``update(ws, u, e, trial)``."""

from .base import Law, Update, Workspace
from .baselines import GradientILC, PDTypeILC
from .constrained import ConstrainedNormOptimalILC
from .norm_optimal import NormOptimalILC
from .plant_inversion import PlantInversionILC, StableInverse, stable_inverse

__all__ = [
    "Law",
    "Update",
    "Workspace",
    "PlantInversionILC",
    "StableInverse",
    "stable_inverse",
    "NormOptimalILC",
    "ConstrainedNormOptimalILC",
    "PDTypeILC",
    "GradientILC",
]
