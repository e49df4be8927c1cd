# The documentation site: `make docs` builds it with `mkdocs build --strict` into site/. The site works from disk
# and offline: site/index.html opened as a file navigates and searches, and no page requests anything from
# another host (no web fonts, no CDN scripts; tests/docs/test_site_browser.py checks it in a browser).
site_name: vtp
site_description: Visuo-tactile predictive models for soft robots — simulate, train, interpret.
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false  # links name .../index.html, which a browser opens from disk (the offline plugin sets it too)

theme:
  name: material
  font: false  # the system's fonts: no request to Google Fonts
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - search.highlight
    - content.code.copy
  palette:
    - scheme: default
      primary: indigo

extra_css:
  - stylesheets/extra.css

extra:
  # the offline plugin's Web Worker shim for search from file://, served from the site instead of a CDN
  polyfills:
    - javascripts/iframe-worker.js

# the generator scripts build pages and the checker reads them; they are not pages themselves
exclude_docs: |
  /gen_*.py
  /check_markdown.py

validation:
  omitted_files: info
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
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite

plugins:
  - search
  - offline  # search/search_index.js beside the index: search from file://
  - glightbox  # a click on a figure opens it at full size
  - gen-files:
      scripts:
        - docs/gen_cli_reference.py
        - docs/gen_config_reference.py
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

nav:
  - Home: index.md
  - Getting started:
      - Install: getting-started/install.md
      - The demo: getting-started/demo.md
      - A first own fit: getting-started/first-fit.md
      - Reading TensorBoard: getting-started/tensorboard.md
  - Concepts:
      - The scene and its sensors: concepts/scene.md
      - The data contract: concepts/data-contract.md
      - The model and its heads: concepts/model.md
      - Metrics and regimes: concepts/metrics.md
      - The baselines: concepts/baselines.md
  - Guides:
      - Changing the scene, generating data: guides/data.md
      - Your own robot's data: guides/own-robot.md
      - The training recipe: guides/recipe.md
      - Sweeps and the paper's figures: guides/sweeps.md
      - Predictor and export: guides/predictor.md
      - Missing sensors: guides/missing-sensors.md
      - Closed-loop control: guides/control.md
      - Running on many machines: guides/many-machines.md
  - Reference:
      - Commands:
          - Overview: reference/cli.md
          - Data: reference/commands/data.md
          - Training and checkpoints: reference/commands/training.md
          - Baselines and comparisons: reference/commands/evaluation.md
          - Interpreting a checkpoint: reference/commands/analyze.md
          - Sweeps and reports: reference/commands/sweeps.md
          - Export: reference/commands/export.md
          - Closed-loop control: reference/commands/control.md
      - Config files: reference/configs.md
      - Python API: reference/api.md
  - Results:
      - results/index.md
      - The demo: results/demo.md
      - Paper scale: results/paper_scale/index.md
      - The paper's grid on data/small: results/paper_grid_small/index.md
      - The learning curve in data: results/data_curve/index.md
      - The next-force floor: results/force_floor/index.md
      - The next force's error budget: results/error_budget/index.md
      - The recipe's ablations: results/recipe/index.md
      - Paper scale before the mirror images: results/recipe/paper_scale_nomirror/README.md
      - The datasets: results/datasets.md
      - The physics step: results/physics_step.md
      - Missing sensors: results/missing_sensors.md
      - A robot from MuJoCo: results/mujoco_finger/index.md
      - Benchmarks: results/benchmarks.md
      - Closed-loop control:
          - results/control/index.md
          - PlaNet's loop: results/control/loop/README.md
          - A variance head: results/control/variance/README.md
          - Foresight: results/control/foresight/README.md
          - Half the budget: results/control/budget64/README.md
          - A next-distance head: results/control/next_distance/README.md
          - Planning within 10 Hz: results/control/planning_time/README.md
  - Contributing: contributing.md
