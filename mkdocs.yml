site_name: TidySim
site_description: Collect people's tidying preferences in a 3D browser simulator, learn them with NeatNet, serve and rate personalised arrangements.
docs_dir: docs
site_dir: build/site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
hooks:
  - mkdocs_hooks.py
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Guides:
      - Running a study: running-a-study.md
      - A study on your own scenes: own-study.md
  - Reference:
      - Command line: cli.md
      - REST API: rest-api.md
      - Dataset format: dataset-format.md
      - Scenes: scenes.md
  - Explanation:
      - Architecture: architecture.md
      - Simulated participants: simulated-participants.md
      - Model: model.md
      - Results: results.md
      - Reliability and security: reliability.md
      - Benchmarks: benchmarks.md
