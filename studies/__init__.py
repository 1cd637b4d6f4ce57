"""Study scripts: one question each (docstring: question and expected answer), a ``main()``, glue only.

Installed as the package ``nnilc_opt.studies`` (the wheel maps this folder there; no top-level
``studies`` package is installed). Run them all with ``nnilc-opt reproduce --out DIR``
(``make reproduce``), or one with ``python -m nnilc_opt.studies.fig5_single_task --out DIR``
(from a checkout, ``python -m studies.fig5_single_task`` works too). The registry, :data:`STUDIES`,
lives in :mod:`nnilc_opt.reproduce`.
"""

from nnilc_opt.reproduce import STUDIES

__all__ = ["STUDIES"]
