# The documentation site: `pip install -e ".[docs]"`, then `mkdocs serve` (or `mkdocs build --strict`,
# as tests/test_docs.py does). README.md, ARCHITECTURE.md, DESIGN_NOTES.md and the notebooks are
# pages of the site without copies in docs/: docs/hooks.py adds them, and every repository file
# a page links to (results files, figures), at its repository path.
site_name: torch_constraints
site_description: Learning task constraints in the operational space formulation (Lin, Ray, Howard, ICRA 2017) in PyTorch
docs_dir: docs
site_dir: site
exclude_docs: |
  /hooks.py
hooks:
  - docs/hooks.py

theme:
  name: material
  font: false  # system fonts: nothing fetched from the network
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

nav:
  - Home: index.md
  - Usage: usage.md
  - Tutorials:
      - notebooks/01_quickstart_toy.ipynb
      - notebooks/02_three_link_arm.ipynb
      - notebooks/03_ar10_hand.ipynb
      - notebooks/04_your_own_data.ipynb
      - notebooks/05_kuka_wiping.ipynb
  - Results: results.md
  - How it works: how_it_works.md
  - When a fit looks wrong: troubleshooting.md
  - Design notes: design_notes.md
  - Architecture: architecture.md
  - API reference:
      - torch_constraints: api/index.md
      - Training: api/training.md
      - Files and recordings: api/io.md
      - Metrics and evaluation: api/metrics.md
      - Control: api/control.md
      - Systems: api/systems.md

# Warnings are errors under --strict: a link to a missing page, file or anchor fails the build.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  nav:
    omitted_files: info  # results files are pages reached through links, not the nav

markdown_extensions:
  - toc:
      permalink: true
      # GitHub's anchors (unicode kept, punctuation dropped), so one link works on both
      slugify: !!python/object/apply:pymdownx.slugs.slugify {kwds: {case: lower}}
  - tables
  - admonition
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false
      include_source: true
      cache: false  # would write .cache/ into the checkout
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # the docstrings are Google style; they document some parameters together
            # ("X, U: ..."), which griffe would report as unknown parameters
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
