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
extra_css:
  - css/api.css
hooks:
  - docs/hooks/reference.py
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [python]
          options:
            docstring_style: google
            docstring_options:
              returns_multiple_items: false
              returns_named_value: false
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: false
            members_order: source
            filters: ["!^_"]
            show_bases: false
            heading_level: 2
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
  - Firmware (C): firmware.md
  - Command line: cli.md
  - API reference: api.md
  - Results:
      - Paper reproduction: results-paper.md
      - Benchmark on BROAD: benchmark.md
      - BROAD, cross-validated: results-broad.md
      - Speed: results-speed.md
      - Studies: studies.md
  - Credits and licences: credits.md
  - Changelog: changelog.md
