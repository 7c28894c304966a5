site_name: mpo-ahrs
site_description: GPS-aided attitude and heading reference system with a Kautz-basis Model Predictive Observer
docs_dir: docs
site_dir: out/site
strict: true
use_directory_urls: false
theme:
  name: mkdocs
  navigation_depth: 3
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
hooks:
  - docs/hooks/reference.py
exclude_docs: |
  hooks/
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Your own data: your-data.md
  - Readers: readers.md
  - Calibration: calibration.md
  - Harmonic calibration: calibration-harmonic.md
  - Estimators: estimators.md
  - Vehicle kinds: vehicles.md
  - Frames and conventions: conventions.md
  - Theory: theory.md
  - Simulator: simulator.md
  - Python API: python-api.md
  - Command line: cli.md
  # - API reference: api.md
  - Results:
      - Paper reproduction: results-paper.md
      - Benchmark on BROAD: benchmark.md
      - BROAD, cross-validated: results-broad.md
      - Speed: results-speed.md
      - Studies: studies.md
  - Credits and licences: credits.md
  - Changelog: changelog.md
