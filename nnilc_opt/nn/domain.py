"""Where a network was trained: input ranges, joint coverage and training references.

:class:`TrainingDomain` is built from the training rows by :func:`nnilc_opt.nn.fit`, saved in the
model file, and read by the seeding rule (:mod:`nnilc_opt.nn.seeding`) before any trial. No torch here.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ConfigError
from .features import readonly
from .settings import is_int

__all__ = ["DOMAIN_BINS", "TrainingDomain"]

#: Cells per feature of the coverage grid of :class:`TrainingDomain`.
DOMAIN_BINS = 20


@dataclass(frozen=True, eq=False)
class TrainingDomain:
    """Where the network was trained: input ranges, joint coverage, training references.

    The inputs ``x`` (raw feature units) are mapped to the unit box of the training ranges,
    :math:`z_i = (x_i - \\mathrm{lo}_i) / (\\mathrm{hi}_i - \\mathrm{lo}_i)`, and the box is cut
    into ``bins`` cells per feature. A cell is *occupied* when a training row falls in it. A
    sample is **covered** when it lies in the box and its cell or a neighbouring cell
    (Chebyshev distance <= 1, the occupied set dilated by one cell) is occupied: the network
    was fitted within about one cell width of it. Two figures per reference:

    * ``coverage``: the fraction of its samples that are covered (1 = in-domain);
    * ``range_distance``: :math:`\\max_{k,i} \\max(0, \\mathrm{lo}_i - x_{ki}, x_{ki} - \\mathrm{hi}_i)
      / (\\mathrm{hi}_i - \\mathrm{lo}_i)`, how far it leaves the box of training ranges, in units of
      the range (0 inside; 0.25 = a quarter of a range beyond it).

    Built by :func:`fit` from the training rows and saved with the model (header key
    ``domain``); ``extra`` holds figures computed by the caller (e.g. the network's residual
    ratio on the lifted model, :func:`nnilc_opt.nn.data.train_effort_model`).
    """

    features: tuple[str, ...]
    lo: np.ndarray
    hi: np.ndarray
    bins: int
    occupied: np.ndarray
    references: tuple[str, ...] = ()
    n_rows: int = 0
    extra: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        lo, hi = readonly(self.lo), readonly(self.hi)
        if lo.shape != (len(self.features),) or hi.shape != lo.shape or not np.all(hi >= lo):
            raise ConfigError(f"TrainingDomain: lo and hi must have one entry per feature with hi >= lo, "
                              f"got {lo.shape}, {hi.shape}")
        if not is_int(self.bins) or self.bins < 1:
            raise ConfigError(f"TrainingDomain.bins must be an int >= 1, got {self.bins!r}")
        occ = np.unique(np.asarray(self.occupied, dtype=np.int64))
        if occ.size and (occ[0] < 0 or occ[-1] >= self.bins ** len(self.features)):
            raise ConfigError("TrainingDomain.occupied: cell index outside the grid")
        occ.setflags(write=False)
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "references", tuple(str(r) for r in self.references))
        object.__setattr__(self, "extra", dict(self.extra))
        object.__setattr__(self, "_grid", None)

    @property
    def width(self) -> np.ndarray:
        w = self.hi - self.lo
        return np.where(w > 0, w, 1.0)

    @classmethod
    def from_rows(cls, features: Sequence[str], x: np.ndarray, references: Sequence[str] = (),
                  bins: int = DOMAIN_BINS, extra: dict | None = None) -> TrainingDomain:
        """The domain of training rows ``x`` (n, F) in raw feature units."""
        x = np.asarray(x, float)
        lo, hi = x.min(axis=0), x.max(axis=0)
        d = cls(tuple(features), lo, hi, int(bins), np.empty(0, np.int64), tuple(references), int(x.shape[0]),
                extra or {})
        inside, idx = d._cells(x)
        return dataclasses.replace(d, occupied=np.unique(idx[inside]))

    def _cells(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = (np.asarray(x, float) - self.lo) / self.width
        inside = np.all((z >= -1e-12) & (z <= 1 + 1e-12), axis=1)
        c = np.clip(np.floor(z * self.bins).astype(np.int64), 0, self.bins - 1)
        idx = np.ravel_multi_index(tuple(c.T), (self.bins,) * len(self.features))
        return inside, idx

    def _dilated(self) -> np.ndarray:
        g = self._grid
        if g is None:
            F, B = len(self.features), self.bins
            occ = np.zeros(B**F, bool)
            occ[self.occupied] = True
            occ = np.pad(occ.reshape((B,) * F), 1)
            g = np.zeros((B,) * F, bool)
            for shift in itertools.product((0, 1, 2), repeat=F):
                g |= occ[tuple(slice(s, s + B) for s in shift)]
            g = g.reshape(-1)
            object.__setattr__(self, "_grid", g)
        return g

    def covered(self, x: np.ndarray) -> np.ndarray:
        """Per-sample coverage flags (bool, shape (n,)) of inputs ``x`` (n, F), raw units."""
        inside, idx = self._cells(x)
        return inside & self._dilated()[idx]

    def range_excess(self, x: np.ndarray) -> np.ndarray:
        """Per-sample distance outside the box of training ranges, in units of the range (n,)."""
        z = (np.asarray(x, float) - self.lo) / self.width
        return np.max(np.maximum(0.0, np.maximum(-z, z - 1.0)), axis=1)

    def assess(self, x: np.ndarray) -> dict[str, float]:
        """``{"coverage", "range_distance"}`` of one reference's inputs (see the class docstring)."""
        return {"coverage": float(np.mean(self.covered(x))), "range_distance": float(np.max(self.range_excess(x)))}

    def to_dict(self) -> dict[str, Any]:
        return {"features": list(self.features), "lo": self.lo.tolist(), "hi": self.hi.tolist(), "bins": self.bins,
                "occupied": self.occupied.tolist(), "references": list(self.references), "n_rows": self.n_rows,
                "extra": self.extra}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainingDomain:
        return cls(tuple(d["features"]), np.asarray(d["lo"], float), np.asarray(d["hi"], float), int(d["bins"]),
                   np.asarray(d["occupied"], np.int64), tuple(d.get("references", ())), int(d.get("n_rows", 0)),
                   dict(d.get("extra", {})))
