"""nnilc_opt: optimization-centric, neural-network-augmented iterative learning control.

Importing the package is cheap: torch is imported only by :mod:`nnilc_opt.nn`.
"""

__version__ = "0.1.0"
