"""nnilc_opt: optimization-centric, neural-network-augmented iterative learning control.

Importing the package is cheap: torch is imported only by :mod:`nnilc_opt.nn`, and it is the optional
extra ``nn`` (``pip install nnilc_opt[nn]``); without it :mod:`nnilc_opt.nn` raises
:class:`~nnilc_opt.errors.MissingExtraError`. The studies are :mod:`nnilc_opt.studies`, the example
configurations the package data ``nnilc_opt.examples`` (see :mod:`nnilc_opt.resources` and
``docs/install.md``).
"""

__version__ = "0.1.0"
