# The documentation site: `.venv/bin/pip install -e '.[docs]' && .venv/bin/mkdocs serve` (http://127.0.0.1:8000).
# CI builds it with `mkdocs build --strict`: a broken link, anchor or API cross-reference fails the build.
site_name: tsfnn
site_description: Validate active-suspension controllers in MuJoCo physics
docs_dir: docs
site_dir: site

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.footer
    - search.highlight
    - content.code.copy
    - toc.follow

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            docstring_section_style: table
            show_root_heading: true
            show_root_full_path: true
            show_source: false
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            merge_init_into_class: true
            show_if_no_docstring: false
            filters: ["!^_"]

# Every internal link and anchor is checked; with --strict each warning fails the build.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.inlinehilite

nav:
  - Home: index.md
  - Getting started:
      - Install and the first run: getting-started.md
      - "Experiments: roads, faults, metrics": experiments.md
  - Your own controller:
      - Controllers: controllers.md
      - "FMUs and the controller contract": fmu.md
      - The Python API: api.md
  - Batches and claims:
      - Batches: batches.md
      - "Claims: tsfnn check": claims.md
  - Recordings: recording.md
  - Vehicles: vehicles.md
  - Fidelity: fidelity.md
  - Robustness: robustness.md
  - The paper's reproduction:
      - The paper scenario, reproduced: paper.md
      - Design and the paper's gaps: design.md
      - The T-S FNN's gains: tsfnn_gains.md
  - Architecture:
      - Architecture: architecture.md
      - Reliability: reliability.md
      - Speed: speed.md
  - Reference:
      - tsfnn: reference/tsfnn.md
      - tsfnn.batch: reference/batch.md
      - tsfnn.envs: reference/envs.md
      - tsfnn.pack: reference/pack.md
      - The controller protocol: reference/controllers.md
