site_name: quadjax
site_description: Adaptive nonlinear MPC (NMPC + L1) of a quadrotor landing on a moving ground vehicle, in JAX
repo_name: quadjax
strict: true
site_dir: site  # ignored by git; not out/, which the README's commands write
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
nav:
  - Home: index.md
  - Guides:
      - Sweeps and Monte-Carlo runs: sweeps.md
      - Tuning and sensitivities: tuning.md
      - Fleets: fleet.md
      - The controller in a robot's loop: realtime.md
  - Results: results.md
  - Model notes: model_notes.md
  - Performance: performance.md
  - Development: development.md
  - API reference:
      - Simulation: api/simulation.md
      - Scenarios: api/scenarios.md
      - Solvers and the OCP: api/ocp.md
      - L1 adaptive control: api/l1.md
      - Constraints: api/constraints.md
      - Touchdown and MuJoCo: api/touchdown.md
      - Real time and ROS 2: api/realtime.md
      - Fleets: api/fleets.md
      - Sweeps: api/sweeps.md
      - Tuning: api/tuning.md
      - Plots: api/plots.md
      - Model and parameters: api/model.md
markdown_extensions:
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.highlight
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            docstring_options:
              returns_named_value: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            separate_signature: true
            show_signature_annotations: true
            merge_init_into_class: true
            show_if_no_docstring: false
