site_name: hdd_rro_env
site_description: Hard-disk-drive track following with RRO and NRRO as Gymnasium environments, with the published RRO compensators as reference policies
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
nav:
  - Home: index.md
  - Environments: environments.md
  - Drives: drives.md
  - Runout: runout.md
  - Scenarios: scenarios.md
  - Reproductions:
      - Thum et al. 2009: reproductions/thum2009.md
      - Wu & Tomizuka 2007: reproductions/wu2007.md
      - Pérez Arancibia et al. 2007: reproductions/perez2008.md
      - Fujimoto 2005: reproductions/fujimoto2005.md
      - Nishina & Fujimoto: reproductions/nishina2009.md
      - IEEJ 2022 dual-stage benchmark: reproductions/ieej2022.md
  - Results: results.md
  - Benchmark table: bench.md
  - Field benchmark table: bench_field.md
  - Training: training.md
  - Speed: speed.md
  - Architecture: architecture.md
  - Reliability: reliability.md
