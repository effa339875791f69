site_name: byot_ray
site_description: Bootstrap Your Own Teacher on Ray - online and offline multi-game policy distillation
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    primary: indigo
markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - def_list
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - 1. Get started: getting-started.md
  - 2. Configuration:
      - Configuration reference: reference/configuration.md
      - How we read the paper: reading.md
  - 3. Algorithms:
      - algorithms/index.md
      - BYOT (byot): algorithms/byot.md
      - Offline policy distillation (offline_pd): algorithms/offline_pd.md
      - Single-game PPO experts (ppo_experts): algorithms/ppo_experts.md
      - Multi-task PPO (multitask_ppo): algorithms/multitask_ppo.md
      - PCGrad (pcgrad): algorithms/pcgrad.md
      - Parameter centroid (centroid): algorithms/centroid.md
  - 4. Evaluation protocol: evaluation.md
  - 5. Offline distillation and datasets: offline-distillation.md
  - 6. Cluster and security:
      - Cluster and token auth: cluster.md
      - Security: security.md
  - 7. Fault tolerance: fault-tolerance.md
  - 8. Monitoring: monitoring.md
  - 9. Reports: reports.md
  - 10. Architecture:
      - architecture.md
      - Models: models.md
      - The GPU path: gpu.md
  - 11. Results:
      - results/index.md
      - The default run: results/default-run.md
      - Learning benchmark: results/learning.md
      - The paper's ablations: results/ablations.md
      - Single-game PPO against published results: ppo_minatar.md
      - Published MinAtar anchors: minatar_published.md
      - Offline distillation: results/offline.md
      - Throughput: results/throughput.md
      - Correctness: results/correctness.md
      - History (superseded measurements): results/history.md
      - Index of result files: results/files.md
  - Glossary: glossary.md
not_in_nav: |
  figures/**/*.md
hooks:
  - scripts/mkdocs_hooks.py
extra_css:
  - stylesheets/extra.css
