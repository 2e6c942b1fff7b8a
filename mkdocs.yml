site_name: ghdbn-torch
site_description: "Growing Hierarchical Dynamic Bayesian Networks in PyTorch and Pyro: learn skills by watching, recognise and imitate them."
repo_name: ghdbn-torch
docs_dir: docs
strict: true
exclude_docs: |
  hooks/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - toc.follow

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true

hooks:
  - docs/hooks/notebooks.py
  - docs/hooks/cli_help.py
  - docs/hooks/readme_results.py

plugins:
  - search
  - autorefs
  - mkdocs-jupyter:
      include: ["notebooks/*.ipynb"]
      execute: !ENV [GHDBN_DOCS_EXECUTE, true]
      allow_errors: false
      include_source: true
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            extensions:
              - docs/hooks/sphinx_roles.py:SphinxRoles
            docstring_style: google
            docstring_options:
              # the code annotates what it chooses to; a docstring that names a parameter the
              # signature lacks is still an error
              warn_missing_types: false
              warn_unknown_params: true
            docstring_section_style: table
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: true
            heading_level: 2

nav:
  - Home: index.md
  - User guide:
      - Learning: guide/learning.md
      - Recognition and filtering: guide/recognition.md
      - Live streams: guide/streams.md
      - Particle filters: guide/particles.md
      - Saving and loading: guide/files.md
      - Command line: guide/cli.md
      - "Scaling: corpora, streams, devices": scaling.md
      - Scaling (Ray, GPUs): scaling.md
      - Figures and results: guide/figures.md
  - Tutorials: []
  - Results: results.md
  - API reference:
      - Overview: api/index.md
      - ghdbn_torch (GHDBN): api/ghdbn.md
      - models: api/models.md
      - inference: api/inference.md
      - experiments: api/experiments.md
      - vision: api/vision.md
      - scenes: api/scenes.md
      - robot: api/robot.md
      - imitation: api/imitation.md
      - scale: api/scale.md
      - palette and synthetic: api/misc.md
  - Design note: design.md
  - How the model is learned: model.md
