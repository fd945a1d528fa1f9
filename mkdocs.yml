site_name: hdd_rro_env
site_description: Hard-disk-drive track following with RRO and NRRO as Gymnasium environments, with the published RRO compensators as reference policies
# where the site is hosted, e.g. SITE_URL=https://user.github.io/hdd-rro-env/ mkdocs build: the
# 404 page's links are absolute and carry its path (unset: the site root)
site_url: !ENV [SITE_URL]
docs_dir: docs
site_dir: site
# pages as page.html, not page/index.html: the built site works opened from disk (file://) as
# well as served
use_directory_urls: false
plugins:
  # the search index, and (offline) the site made to work from file:// with search included
  - search
  - offline
theme:
  name: material
  # the system fonts: no request to Google Fonts, so pages look the same offline
  font: false
  features:
    - navigation.sections
    - content.code.copy
extra:
  # the offline plugin's Web Worker shim, shipped with the site (it would load it from unpkg.com):
  # the search works from file:// without a network
  polyfills:
    - assets/javascripts/iframe-worker-shim.js
markdown_extensions:
  - tables
  - admonition
  # collapsible blocks (??? info "..."): the wide tables fold away under their summaries
  - pymdownx.details
  - pymdownx.superfences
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
  - Deploy: deploy.md
  - Speed: speed.md
  - Architecture: architecture.md
  - Reliability: reliability.md
