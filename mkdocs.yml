site_name: vfkit
site_description: Virtual-fixture primitives and a simulated PUMA 560 station for human-robot shared control
exclude_docs: |
  hooks.py
theme:
  name: readthedocs
  navigation_depth: 3
docs_dir: docs
strict: true
hooks:
  - docs/hooks.py
validation:
  anchors: warn
  unrecognized_links: warn

nav:
  - Home: index.md
  - User guide:
      - Install: guide/install.md
      - First run: guide/first-run.md
      - The station page: guide/station.md
      - The station from Python: guide/python.md
      - Fixtures: guide/fixtures.md
      - Your own fixture: guide/your-fixture.md
      - Scene files: guide/scenes.md
      - Command line: guide/cli.md
  - Theory: theory.md
  - Architecture: architecture.md
  - Constraints: constraints.md
  - Telemanipulation: teleop.md
  - The seed's study: study.md
  - User-specified fixtures: specify.md
  - Vision: vision.md
  - Recordings: recording.md
  - Safety: safety.md
  - Benchmarks: benchmarks.md
  - API reference:
      - vfkit.geometry: api/geometry.md
      - vfkit.fixtures: api/fixtures.md
      - vfkit.robot: api/robot.md
      - vfkit.control: api/control.md
      - vfkit.sim: api/sim.md
      - vfkit.station: api/station.md
      - vfkit.teleop: api/teleop.md
      - vfkit.scene: api/scene.md
      - vfkit.study: api/study.md
      - vfkit.specify: api/specify.md
      - vfkit.vision: api/vision.md
      - vfkit.experiments: api/experiments.md

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_object_full_path: false
            show_signature_annotations: false
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2
            merge_init_into_class: true
            show_if_no_docstring: true

markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
