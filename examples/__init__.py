"""Example run configurations (TOML), installed as the data package ``nnilc_opt.examples``.

Read them with :func:`nnilc_opt.resources.example_path`; this file only makes the folder a package
(setuptools editable installs cannot map a namespace sub-package).
"""
