"""Sub-commands built on the stability check, the NN, the rig-log tools and the reproduction."""

from __future__ import annotations


def register(sub) -> None:
    """Add the extra sub-commands to the ``nnilc-opt`` parser."""
    return None
