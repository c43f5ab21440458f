# The docs site: `make docs` builds it into build/site (mkdocs build --strict).
#
# Why MkDocs (Material + mkdocstrings) rather than Sphinx: the pages already are Markdown
# (README.md and docs/*.md read the same on GitHub and on the site), the whole site is this one
# config file, and mkdocstrings' Python handler reads the Google-style docstrings the code has
# without a second markup language (reST) or an autodoc extension per module.
site_name: hmrcs-marl
site_description: >-
  Multi-agent RL environments (PettingZoo) for human-multi-robot coordination under
  null-space-based behavioral control, reproducing Huang et al., FITEE 2022.
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # The subpackages live in top-level folders (setup.cfg's package_dir), which griffe's
          # finder cannot see: `make layers` lays the package out as installed, in links.
          paths: [build/layers]
          options:
            docstring_style: google
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_submodules: false
            members_order: source
            heading_level: 2
            show_if_no_docstring: false
            # The types are in the signatures (annotations), not repeated in the Args: entries.
            docstring_options:
              warn_missing_types: false
            filters: ["!^_"]
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn

nav:
  - Home: index.md
  - Using it:
      - The environment: environment.md
      - Scenarios: scenarios.md
      - Human models: human_models.md
      - The knowledge base: knowledge_base.md
      - The command line: cli.md
      - Metrics: metrics.md
  - Training:
      - hmrcs train (RLTS): training.md
      - Other trainers: trainers.md
      - Gymnasium vector env: gymnasium.md
      - Supervisors from any trainer: supervisors.md
  - Results:
      - Reproduction (Table 2): reproduction.md
      - Figures: figures.md
      - Sweeps: sweeps.md
      - Benchmarks: benchmarks.md
  - Beyond the paper:
      - Fleets: fleet.md
      - Be the operator: operate.md
      - Traces and videos: traces.md
  - Design: design.md
  - API reference:
      - api/index.md
      - Core: api/core.md
      - Scenarios and checkpoints: api/scenarios.md
      - Human models: api/human_models.md
      - Environments: api/envs.md
      - Agents: api/agents.md
      - Knowledge base: api/knowledge_base.md
      - Evaluation: api/eval.md
      - Command line: api/cli.md
