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
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Estimators: estimators.md
  - Frames and conventions: conventions.md
  - Theory: theory.md
  - Results:
      - Paper reproduction: results-paper.md
      - Speed: results-speed.md
  - Changelog: changelog.md
