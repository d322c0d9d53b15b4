site_name: needlesteer
site_description: Plan and simulate bevel-tip flexible needle insertion into deforming soft tissue
docs_dir: docs
# the build hook is code, not a page
exclude_docs: |
  hooks/

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            # bare doctests shown as code, not as quotes and cross-references
            extensions:
              - docs/hooks/griffe_doctests.py:DoctestsAsCode
            docstring_style: numpy
            members_order: source
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            show_signature: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            show_source: false
            filters: ["!^_"]
            heading_level: 2

# the scenario and plan file tables are generated from the code (docs/hooks/file_formats.py)
hooks:
  - docs/hooks/file_formats.py

markdown_extensions:
  - admonition
  - tables
  - attr_list
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.snippets:
      # benchmarks/RESULTS.md is included from the repository root, its one source
      base_path: ["."]
      check_paths: true

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started:
      - Quickstart: getting-started/quickstart.md
  - How-to guides:
      - Using needlesteer from Python: how-to/python.md
      - Calibrating to your phantom: how-to/calibration.md
      - Executing a plan in a world that differs: how-to/worlds.md
      - Steering in closed loop: how-to/closed-loop.md
      - Reproducing the paper's experiment: how-to/reproduction.md
      - Outputs a robot can trust: how-to/outputs.md
      - Simulating and planning in 3D: how-to/three-d.md
      - Planning in anatomy: how-to/anatomy.md
      - Running a study on Dask: how-to/studies.md
  - Explanation:
      - How the planner works: explanation/planner.md
      - The tissue model: explanation/tissue-model.md
      - The architecture: explanation/architecture.md
  - Reference:
      - The scenario file: reference/scenario-file.md
      - The plan file: reference/plan-file.md
      - Python API:
          - reference/api/index.md
          - "needlesteer (the public API)": reference/api/needlesteer.md
          - needlesteer.scenario: reference/api/scenario.md
          - needlesteer.planning: reference/api/planning.md
          - needlesteer.tissue: reference/api/tissue.md
          - needlesteer.simulate: reference/api/simulate.md
          - needlesteer.closed_loop: reference/api/closed_loop.md
          - needlesteer.study, needlesteer.robust: reference/api/study.md
          - needlesteer.calibration: reference/api/calibration.md
          - needlesteer.io: reference/api/io.md
          - needlesteer.kinematics: reference/api/kinematics.md
          - needlesteer.cost: reference/api/cost.md
          - needlesteer.anatomy: reference/api/anatomy.md
          - needlesteer.se3: reference/api/se3.md
          - needlesteer.reachability: reference/api/reachability.md
          - needlesteer.plot: reference/api/plot.md
      - Benchmarks: reference/benchmarks.md
