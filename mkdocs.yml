site_name: capfloor
site_description: Find the smallest MINERVA policy that still solves a fixed robot task set.
docs_dir: docs
site_dir: site
strict: true
theme:
  name: mkdocs
markdown_extensions:
  - attr_list
  - tables
  - fenced_code
  - toc:
      permalink: true
nav:
  - Home: index.md
  - How a floor is decided: statistics.md
  - Study files: studies.md
  - Task sets: tasksets.md
  - The run directory: runs.md
  - Results: results.md
  - Benchmarks: benchmarks.md
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
