# The docs site: mkdocs build --strict (what CI checks), or mkdocs serve for a live preview.
# Tools: pip install -e ".[docs]"
site_name: starnav
site_description: Deep-learning celestial navigation in space, on the real star sky rendered with Blender.
docs_dir: docs
site_dir: build/site   # build/ is git-ignored
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - admonition
  - attr_list
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            show_source: false
            docstring_style: google
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            show_if_no_docstring: false

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guides:
      - Generating data: guides/generate.md
      - "The probe: rigs, attitude, velocity": guides/probe.md
      - The solar system in view: guides/solar-system.md
      - Sensor realism: guides/sensor.md
      - Blender: guides/blender.md
      - Training, evaluation, prediction: guides/training.md
      - Solving a dataset: guides/solving.md
      - Solving a photograph: guides/solve-image.md
      - What a star camera can tell: guides/observe.md
      - Running at scale: guides/scale.md
      - The container image: guides/container.md
  - Concepts:
      - Frames and conventions: concepts/frames.md
      - Dataset format: concepts/dataset-format.md
      - Determinism: concepts/determinism.md
      - Architecture: concepts/architecture.md
  - Results:
      - results/index.md
      - The learning ablation: results/learning.md
      - Benchmarks: results/benchmarks.md
      - Measurements:
          - Seed experiment table: results/results.md
          - Learned vs solved (ResNet-18): results/learned_vs_solved.md
          - Learned vs solved (stars_phase): results/learned_vs_solved_stars_phase.md
          - The hybrid against lost in space: results/bench_hybrid.md
          - stars_phase beside the paper's recipe: results/learning_stars_phase.md
          - "stars_phase: data and star distance models": results/stars_phase_scaling.md
          - "Solar: a network, one epoch": results/solar_network.md
          - "Solar: a network, 6 epochs": results/solar_network_e6.md
          - "Solar: images + time, 20 epochs": results/solar_network_time_e20.md
          - "Solar: network and solver": results/solar_hybrid.md
          - "Solar: the whole ecliptic (ecliptic6)": results/solar6_network.md
          - The solver with bodies as beacons: results/solve_bodies.md
          - "Body centres: figure and covariance": results/body_centres.md
          - "Solver sigmas on sensor frames": results/solve_sigmas.md
          - The sensor model compiled: results/sensor_kernels.md
          - The sensor model's numpy floor: results/sensor_floor.md
          - "solve-image against tetra3: the epoch": results/solve_image_epoch.md
          - "solve-image against tetra3: speed": results/solve_image_speed.md
          - "solve-image on real star-camera frames": results/solve_image_real_frames.md
  - API reference:
      - reference/index.md
      - catalogs: reference/catalogs.md
      - The starnav base: reference/base.md
      - starnav.geometry: reference/geometry.md
      - starnav.io: reference/io.md
      - starnav.sky: reference/sky.md
      - starnav.probe: reference/probe.md
      - starnav.data: reference/data.md
      - starnav.render: reference/render.md
      - starnav.sensor: reference/sensor.md
      - Options, observe, generate: reference/pipeline.md
      - starnav.solve: reference/solve.md
      - starnav.cli: reference/cli.md
      - trainer: reference/trainer.md
      - blender_gen: reference/blender_gen.md
