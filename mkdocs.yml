# The documentation site: `mkdocs build --strict` -> site/ (the `docs` extra installs the tools).
# It builds and reads offline: the formulas become MathML at build time (docs/hooks.py), and no
# page loads anything from the network.
site_name: mhekf-jax
site_description: >-
  A Multi-Hypothesis Extended Kalman Filter in JAX: one smooth track from noisy
  open-vocabulary detections.
docs_dir: docs
site_dir: site
strict: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The filter: filter.md
  - Design notes: DESIGN.md
  - Command line: cli.md
  - Sweeps on a cluster: cluster.md
  - Performance: performance.md
  - Notebooks:
      - notebooks/index.md
      - notebooks/01_quickstart.ipynb
      - notebooks/02_real_sequence.ipynb
      - notebooks/03_parameter_sweeps.ipynb
      - notebooks/04_hindsight_and_tuning.ipynb
      - notebooks/05_open_vocabulary_detectors.ipynb
      - notebooks/06_every_instance.ipynb
      - notebooks/07_motion_regimes.ipynb
  - API reference:
      - api/index.md
      - The filter: api/filter.md
      - Every instance: api/objects.md
      - Analysis: api/analysis.md
      - Files: api/io.md
      - Data: api/data.md
      - Evaluation: api/eval.md
      - Detectors: api/detect.md
      - Video and drawing: api/viz.md
      - NumPy reference: api/reference.md
      - Command (Python): api/cli.md

exclude_docs: |
  hooks.py
  griffe_examples.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  font: false  # no Google Fonts: the site needs no network to read
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

hooks:
  - docs/hooks.py

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_css:
  - stylesheets/math.css

plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false
      include_source: true
      cache: false
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_examples.py:ExampleSections
            docstring_style: google
            docstring_options:
              ignore_init_summary: true
              # the types are in the signatures where there are any, and in the prose
              warn_missing_types: false
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: false
            show_submodules: false
            heading_level: 2
