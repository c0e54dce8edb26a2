# The documentation site: `make docs` (mkdocs build --strict into build/site); `make test`
# builds it too, so a broken link or a page missing from the nav fails the suite. Offline:
# no web fonts, no plugin that downloads; docs/hooks.py writes the OpenAPI document of the
# service into the site and renders docs/api.md from it.
site_name: pumpsched
site_description: Pump scheduling for a water works — simulator, learned policies, service
docs_dir: docs
site_dir: build/site
strict: true
exclude_docs: |
  hooks.py

theme:
  name: material
  font: false
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy

nav:
  - Home: index.md
  - Operators: operators.md
  - Data: data.md
  - Training: training.md
  - Evaluation: evaluation.md
  - The objective problem: objective.md
  - The service: service.md
  - The REST API: api.md
  - Security and limits: security.md
  - The engine: engine.md
  - The command line: cli.md
  - Benchmarks: benchmarks.md
  - Reference: reference.md

validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

markdown_extensions:
  - tables
  - attr_list
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight:
      use_pygments: true

hooks:
  - docs/hooks.py

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
