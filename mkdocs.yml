site_name: sphcloth
site_description: SPH fluid two-way coupled with cloth, in NVIDIA Warp
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
hooks:
  - docs/hooks.py
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            show_source: false
            show_root_heading: true
            members_order: source
            docstring_style: google
            merge_init_into_class: true
exclude_docs: |
  hooks.py
  __pycache__/
nav:
  - Getting started: index.md
  - Scene file reference: reference/scene.md
  - Command line reference: reference/cli.md
  - Python API: api.md
  - Scenes, command line and Python: usage.md
  - Methods: methods.md
  - Models: models.md
  - Training datasets: datasets.md
  - Extending: extending.md
  - GPU check: gpu-check.md
  - Limitations: limitations.md
