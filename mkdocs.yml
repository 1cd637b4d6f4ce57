# The documentation site: `mkdocs serve` (live preview) or `mkdocs build --strict` (into site/).
# Builds offline: nothing is fetched at build time. MathJax (math) is referenced by URL in the HTML
# and loaded by the reader's browser. The API pages are generated at build time from the docstrings
# by docs/_hooks/api_pages.py (one page per public module); docs/_hooks/griffe_rst.py turns the
# docstrings' reST (.. math::, :math:, :class:, :func:) into Markdown. tests/test_docs_site.py builds it.
site_name: nnilc_opt
site_description: Neural-network-augmented, optimization-centric iterative learning control of a motion stage with friction
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: true

exclude_docs: |
  _hooks/
  report/metrics.json

not_in_nav: |
  /api/**

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

watch:
  - nnilc_opt        # docstring edits rebuild the API pages under mkdocs serve
  - studies

hooks:
  - docs/_hooks/api_pages.py

theme:
  name: material
  font: false            # system fonts: no request to a font CDN
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - navigation.footer
    - toc.follow
    - search.highlight
    - content.code.copy
    - content.tooltips     # link titles (the target object of an API link) as styled tooltips
  palette:
    - scheme: default
      primary: indigo
      toggle:
        icon: material/weather-night
        name: Dark mode
    - scheme: slate
      primary: indigo
      toggle:
        icon: material/weather-sunny
        name: Light mode

extra_css:
  - stylesheets/extra.css
extra_javascript:
  - javascripts/mathjax.js
  - https://unpkg.com/mathjax@3/es5/tex-mml-chtml.js

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            extensions:
              - !relative $config_dir/docs/_hooks/griffe_rst.py
            show_root_heading: true
            show_root_full_path: true
            heading_level: 1
            show_source: false
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            docstring_section_style: table
            show_if_no_docstring: false

nav:
  - Getting started:
      - Home: index.md
      - README (quick tour): readme.md
      - Install: install.md
      - Architecture: architecture.md
      - Notation: notation.md
  - Theory:
      - Theory: theory.md
      - The ILC problem object: problem.md
      - The reference rig model: rig-model.md
      - Stability check: stability.md
      - Kalman filtering: kalman.md
      - The effort network: nn.md
  - How-to:
      - Run a campaign on a real rig: howto-real-rig.md
      - Identify a rig from a log: identification.md
  - Reference:
      - Command line: cli.md
      - Configuration files: config.md
      - Campaign log format: log-format.md
      - API:
          - Overview: api.md
  - Report:
      - Reproduction report: report/REPORT.md
