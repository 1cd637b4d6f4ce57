"""Progress bars for training and campaigns: tqdm on a terminal, nothing otherwise (no torch here)."""

from __future__ import annotations

import sys
from typing import Any

__all__ = ["progress_bar"]


def progress_bar(total: int, desc: str, enabled: bool, unit: str = "it") -> Any:
    """A tqdm bar on stderr when ``enabled`` and stderr is a terminal, else None.

    tqdm is optional (installed with the ``nn`` extra); without it there is no bar.
    """
    if not enabled or not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False, dynamic_ncols=True)
