# The documentation site: `make docs` builds it into site/ (static, offline, strict: a broken link
# or reference fails the build). The HTTP reference is generated from the OpenAPI document (docs/hooks.py).
site_name: pliant
site_description: Ground control and teleoperation for a micro overactuated aerial manipulator
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.typecheck]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: false
            members_order: source
            show_signature_annotations: true
            separate_signature: true
            heading_level: 3
hooks:
  - docs/hooks.py
markdown_extensions:
  - attr_list
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
# Pages other work adds (docs/foxglove.md, docs/folding.md, docs/console.md) go in the sections below.
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Operating:
      - Operator guide: operator.md
      - Security: security.md
      - Real hardware and SITL: hardware.md
      - The console in the field: console.md
      - Foxglove: foxglove.md
  - Scripting:
      - Tutorial: scripting.md
      - Missions and the client: missions.md
      - Python API: api.md
      - HTTP and WebSocket: http.md
  - Reference:
      - Safety contract: safety.md
      - Parameter files: parameters.md
      - The simulator and the experiments: simulator.md
      - Folding monitor: folding.md
  - Results:
      - Benchmarks: benchmarks.md
      - Mutation testing: mutation.md
exclude_docs: |
  hooks.py
