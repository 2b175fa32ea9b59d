# The documentation site: the Markdown pages of docs/ and an API reference
# generated from the docstrings (docs/api.md). Build offline with
#   pip install -e ".[docs]" && mkdocs build --strict
site_name: igtrack_jax
site_description: JAX Monte Carlo engine for information-driven UAV target tracking
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  griffe_roles.py
theme:
  name: mkdocs
nav:
  - Tutorial: tutorial.md
  - File formats: formats.md
  - Architecture: architecture.md
  - Theory: theory.md
  - Several targets: multitarget.md
  - Adding an objective: adding_an_objective.md
  - Deviations: deviations.md
  - Results: results.md
  - Performance: performance.md
  - Scaling: scaling.md
  - Reliability: reliability.md
  - Sensitivity: sensitivity.md
  - Objective research: objectives.md
  - Closed-loop design: design.md
  - API reference:
      - Core: api.md
      - Application: api_app.md
markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_roles.py
            docstring_style: google
            docstring_options:
              # Parameters need not be annotated; a documented parameter that is
              # not in the signature still warns (and fails the strict build).
              warn_missing_types: false
              warn_unknown_params: true
              # "Returns:" is one description, not a list of named values.
              returns_multiple_items: false
              returns_named_value: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: false
            separate_signature: false
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true
            show_if_no_docstring: false
validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    # Pages link to repository files outside docs/ (the README, studies/, examples/):
    # valid in the repository, not part of the site. tests/test_api_docs.py checks
    # that every such link names an existing file and that no other link is broken.
    not_found: info
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
