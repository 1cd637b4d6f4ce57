"""Study scripts: one question each (docstring: question and expected answer), a ``main()``, glue only.

Run them all with ``nnilc-opt reproduce --out DIR`` (``make reproduce``), or one with
``python -m studies.fig5_single_task --out DIR``.
"""

STUDIES = [
    "fig7_pi_friction",
    "fig5_single_task",
    "fig6_reference_change",
    "fig9_frequencies",
    "fig10_nn_augmented",
    "nn_features",
    "kalman_bandwidth",
    "laws_compared",
    "robustness",
    "table1_preset",
    "emps_ilc",
]
