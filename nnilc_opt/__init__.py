"""nnilc_opt: optimization-centric, neural-network-augmented iterative learning control.

Importing the package is cheap: torch, the optional extra ``nn`` (``pip install nnilc_opt[nn]``), is
imported only when an effort network of :mod:`nnilc_opt.nn` is trained, loaded or evaluated. Importing
:mod:`nnilc_opt.nn` itself does not import torch; without torch, using a network raises
:class:`~nnilc_opt.errors.MissingExtraError` with one line naming the extra. The studies are
:mod:`nnilc_opt.studies`, the example configurations the package data ``nnilc_opt.examples`` (see
:mod:`nnilc_opt.resources` and ``docs/install.md``).
"""

__version__ = "0.1.0"
