site_name: exo-cli
site_description: Experiment and data-analysis toolkit for the spine-inspired, cable-driven soft back exoskeleton
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks/
hooks:
  - docs/hooks/reference.py
extra_css:
  - stylesheets/extra.css
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.suggest
  palette:
    - scheme: default
      primary: indigo
markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - def_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.superfences
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.arithmatex:
      generic: true
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
nav:
  - Home: index.md
  - Tutorials:
      - tutorials/index.md
      - The first trial on the simulated plant: tutorials/first-trial-sim.md
      - The first trial on the rig, from the emulator to a person: tutorials/first-trial-rig.md
      - Rehearse a study: tutorials/rehearse-a-study.md
  - How-to guides:
      - how-to/index.md
      - Dry-run a rig file: how-to/dry-run-rig.md
      - Set up real-time scheduling: how-to/realtime.md
      - Identify, replay and tune a twin: how-to/twin.md
      - Simulate on a measured plant: how-to/plant-files.md
      - Bench experiments: how-to/bench.md
      - Long trials, memory and disk: how-to/long-trials.md
      - Sweeps on a Dask cluster: how-to/sweeps.md
      - Import and export: how-to/import-export.md
      - Live view and LSL: how-to/live-lsl.md
      - Record EMG: how-to/emg.md
      - Record LSL streams with a trial: how-to/lsl-emg.md
      - Run a study: how-to/study.md
      - Drives (CiA 402, ODrive): how-to/drives.md
  - Reference:
      - reference/index.md
      - Commands: reference/cli.md
      - Protocol file keys: reference/protocol-keys.md
      - Rig file keys: reference/rig-keys.md
      - Plant parameter keys: reference/plant-keys.md
      - Trial file format: reference/trial-format.md
      - Analysis JSON: reference/analysis-json.md
      - Python API: reference/api.md
  - Explanation:
      - explanation/index.md
      - The controller: explanation/controller.md
      - The simulated plant: explanation/simulated-plant.md
      - The safety supervisor: explanation/safety.md
      - Timing on a PC: explanation/timing.md
      - How far to trust a twin: explanation/trust-a-twin.md
      - Sensitivity: explanation/sensitivity.md
