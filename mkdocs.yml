# The docs site: `make docs` builds it into build/site; `make lint` runs `mkdocs build --strict`.
site_name: aobake
site_description: Offline ambient-occlusion and bent-normal baker
docs_dir: docs
site_dir: build/site
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  palette:
    scheme: default

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Tutorial: tutorial.md
  - Guides:
      - Engines: guides/engines.md
      - High-to-low: guides/high-to-low.md
      - Configs and batch builds: guides/batch.md
      - Scene controls: guides/scene-controls.md
      - The hardware bake and compare: guides/hardware-bake.md
      - Animation: guides/animation.md
      - Environment lighting: guides/environment-lighting.md
      - Scale out: guides/scale-out.md
      - Terrain: guides/terrain.md
      - Texture sets: guides/texture-sets.md
      - The atlas and texel density: guides/atlas.md
  - Reference:
      - Options: reference/options.md
      - Config keys: reference/config.md
      - Outputs and conventions: reference/outputs.md
      - Command line: reference/cli.md
  - Guarantees: guarantees.md
  - Benchmarks: benchmarks.md
  - Architecture: architecture.md
  - Contributing: contributing.md
