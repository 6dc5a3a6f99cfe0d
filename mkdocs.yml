site_name: msmctl
site_description: Experiment runner for hysteresis modelling, identification and position control of MSM actuators
docs_dir: docs
site_dir: site
# the built-in theme: nothing to install beyond mkdocs itself
theme:
  name: mkdocs
  navigation_depth: 3

nav:
  - Home: index.md
  - Quick start: quickstart.md
  - Reference:
      - Spec: spec.md
      - CLI: cli.md
      - HDF5 run file: runfile.md
      - msmtarget and protocol v3: target.md
      - Export and recorded runs: export.md
  - Guides:
      - Reproducing the thesis: thesis.md
      - Identification: identification.md
      - The closed loop: loop.md
      - Running msmctl on a rig: hardware.md
      - Maintainer's map: maintainers.md
  - Python API: api.md

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - admonition

# every link and anchor must resolve: mkdocs build --strict turns these into errors
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            # :func:`x` and the other Sphinx roles of the docstrings, as code spans
            extensions:
              - docs/_ext/sphinx_roles.py:SphinxRoles
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

# the griffe extension is build code, not a page or an asset of the site
exclude_docs: |
  _ext/
