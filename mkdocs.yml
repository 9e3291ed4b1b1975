# The user guide: `pip install ".[docs]" && mkdocs build --strict` (site in site/).
# Pages are Markdown in docs/; the API reference is read from the docstrings in python/ by
# mkdocstrings (griffe, statically: no compiled module is needed). --strict makes every
# warning an error, broken internal links and anchors included (validation below).
site_name: rcmdp
site_description: Robust and robust-constrained MDPs (Russel et al., arXiv:2108.02701), Rust core
docs_dir: docs
site_dir: site
use_directory_urls: false  # links work from file:// too

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - content.code.copy
    - toc.follow
  palette:
    - scheme: default
      primary: indigo
      accent: indigo

nav:
  - Home: index.md
  - User guide:
      - Data to policy: data.md
      - Ambiguity sets: ambiguity-sets.md
      - Solvers: solvers.md
      - Constrained optimisation: constrained.md
      - Distributed solves: distributed.md
      - Examples: examples.md
  - Results:
      - The paper's experiments: experiments.md
      - Performance: performance.md
      - Benchmark log: results.md
  - API reference:
      - rcmdp: api/index.md
      - Algorithms and Lyapunov: api/algorithms.md
      - Data, files, adapters: api/data.md
      - Distributed: api/distributed.md
      - Domains and experiments: api/domains.md
      - Command line: api/cli.md
  - Project:
      - Reliability: RELIABILITY.md
      - Architecture: architecture.md

extra_css:
  - stylesheets/extra.css

exclude_docs: |
  hooks.py
  figures/**/*.md

hooks:
  - docs/hooks.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [python]
          options:
            docstring_style: null  # free-form Markdown; hooks.py converts the few numpydoc sections
            extensions:
              - docs/hooks.py:DocstringMarkup
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_signature_annotations: false
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            heading_level: 2
