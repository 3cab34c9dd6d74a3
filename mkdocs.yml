# The documentation site: `.venv/bin/pip install -e ".[docs]"`, then `.venv/bin/mkdocs build --strict`
# (writes site/; `mkdocs serve` previews it). CI builds it with --strict: any warning fails.
site_name: iql_torch
site_description: Batched tabular and neural Q-learning path planning on grid maps, with a TorchRL shell
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Tutorial:
      - Getting started: getting-started.md
  - How-to:
      - Recipes: recipes.md
      - Larger maps: large-maps.md
      - Neural Q-learning: neural.md
      - Sweeps: sweeps.md
      - Robot maps: robot-maps.md
      - Gymnasium: gymnasium.md
  - Reference:
      - Environment and rewards: environment.md
      - Command line: command-line.md
      - API:
          - core: api/core.md
          - world: api/world.md
          - learn: api/learn.md
          - train: api/train.md
          - viz: api/viz.md
          - rl: api/rl.md
          - gym: api/gym.md
          - experiments: api/experiments.md
          - cli: api/cli.md
  - Explanation:
      - Design: design.md
      - Reproduction: reproduction.md
  - Results:
      - Performance: performance.md
      - Larger maps: large-maps-results.md
      - Neural Q-learning: neural-results.md
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            extensions:
              - scripts/griffe_examples.py:DoctestExamples
              - scripts/griffe_roles.py:SphinxRoles
            docstring_style: google
            docstring_options:
              # the docstrings document grouped parameters ("alpha, gamma: ...") and leave types to the
              # signatures; broken cross-references still fail the strict build
              warn_unknown_params: false
              warn_missing_types: false
            show_submodules: true
            show_source: false
            show_root_heading: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
