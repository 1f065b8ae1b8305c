site_name: nrdf-manifolds
site_description: Neural Riemannian Distance Field pose priors on the product-quaternion manifold, for geoopt and pymanopt
docs_dir: docs
site_dir: site
strict: true
theme:
  name: readthedocs
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
  - pymdownx.superfences
validation:
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_submodules: true
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            show_signature_annotations: true
            separate_signature: true
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
nav:
  - Home: index.md
  - Usage: usage.md
  - Design: design.md
  - What differs from the paper: deviations.md
  - Data: data.md
  - Training: training.md
  - Fitting: fitting.md
  - Benchmarks: benchmarks.md
  - The paper's released prior: official-prior.md
  - Command line: cli.md
  - API reference:
      - api/index.md
      - api/math.md
      - api/manifolds.md
      - api/data.md
      - api/labels.md
      - api/model.md
      - api/optim.md
      - api/tasks.md
      - api/baselines.md
      - api/cli.md
      - api/utilities.md
  - Stored results:
      - results/index.md
      - results/denoise.md
      - results/field_gradient.md
      - results/fit.md
      - results/fit_sweep.md
      - results/fm_grad_loss.md
      - results/generate.md
      - results/heldout_contents.md
      - results/ik.md
      - results/knn.md
      - results/manifold_ops.md
      - results/labelling.md
      - results/mirror.md
      - results/own_prior.md
      - results/prop2_vs_exact.md
      - results/recipe_variants.md
      - results/sampler_histograms.md
      - results/scale.md
      - results/step_rules.md
      - results/stream.md
      - results/throughput.md
      - results/train.md
      - results/train-500k.md
      - results/train-hand.md
      - results/train_baselines.md
