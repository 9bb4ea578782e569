site_name: coalform
site_description: >-
  Coalition formation for robotic collectives: the services model, faithful distributed
  algorithms, exact optima and an experiment harness.
repo_name: coalform
docs_dir: docs
exclude_docs: |
  hooks/
strict: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

theme:
  name: material
  # no Google Fonts: nothing is fetched at build time or by the pages
  font: false
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle:
        icon: material/brightness-7
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/brightness-4
        name: Light mode

hooks:
  - docs/hooks/algorithms_page.py
  - docs/hooks/mathjax.py

plugins:
  - search
  - autorefs:
      resolve_closest: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            extensions:
              - docs/hooks/sphinx_roles.py:SphinxRoles
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            inherited_members: false
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            docstring_section_style: table
            summary: true
            show_if_no_docstring: true
  - mkdocs-jupyter:
      execute: true
      allow_errors: false
      # always execute against the current code (a cached render would hide a broken cell)
      cache: false
      include_source: true
      include: ["examples/*.ipynb"]

markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - footnotes
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite
  - pymdownx.snippets
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true

# MathJax is copied into the site from the django-static-mathjax package (docs/hooks/mathjax.py)
extra_javascript:
  - javascripts/mathjax.js
  - assets/mathjax/tex-chtml.js

nav:
  - Home: index.md
  - User guide:
      - Problems: guide/problems.md
      - Command line: guide/cli.md
      - Algorithms: guide/algorithms.md
      - Registered algorithms: guide/registered-algorithms.md
      - GRAPE: grape.md
      - Simultaneous descending auction: sda.md
      - service-flow: service-flow.md
      - Policies: policies.md
      - The network model: network.md
      - Dynamic missions: guide/missions.md
      - Deploying on robots: guide/deploying.md
      - Adding an algorithm: adding-an-algorithm.md
      - Experiments: guide/experiments.md
      - Slurm: slurm.md
      - The report: guide/report.md
      - Reproduction: reproduction.md
      - Architecture: architecture.md
  - Worked example: examples/worked-example.ipynb
  - API reference:
      - api/index.md
      - coalform.problem: api/problem.md
      - coalform.pipeline: api/pipeline.md
      - coalform.allocation: api/allocation.md
      - coalform.optimum: api/optimum.md
      - coalform.algorithms: api/algorithms.md
      - coalform.swarm: api/swarm.md
      - Built-in algorithms: api/builtin-algorithms.md
      - coalform.network: api/network.md
      - coalform.dynamics: api/dynamics.md
      - coalform.experiments: api/experiments.md
      - coalform.analysis: api/analysis.md
      - coalform.testing: api/testing.md
      - Errors, seeds, limits, outputs: api/support.md
