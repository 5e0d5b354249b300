# The project's documentation: `.venv/bin/mkdocs build --strict` (tests/test_docs.py builds it
# into a temporary folder and fails on any warning) or `.venv/bin/mkdocs serve` to read it.
# MkDocs' own theme and Python-Markdown's own extensions: the build needs no network, and
# highlight.js (which the theme would load from a CDN) is off, so the site opens offline too.
site_name: skylight
site_description: Plan, fly and review a planetary rover's imaging of pit walls under moving sunlight.
docs_dir: docs
strict: true

theme:
  name: mkdocs
  highlightjs: false
  navigation_depth: 3

markdown_extensions:
  - toc:
      permalink: true
  - tables
  - fenced_code
  - admonition
  - attr_list
  - def_list

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Architecture: architecture.md
  - The OPTWIND formulation: formulation.md
  - User guide:
      - Scenarios and plans: guide/scenarios.md
      - Teams of rovers: guide/teams.md
      - The model loop: guide/model.md
      - An objective that predicts the model: guide/objective.md
      - Missions and faults: guide/missions.md
      - Campaigns: guide/campaigns.md
      - Ground review: guide/ground.md
  - Operations: operations.md
  - Results:
      - Overview: results/index.md
      - OPTW and the routing solver: results/optw.md
      - The single-route OPTW, compiled: results/optw_single.md
      - Routing knobs measured not to pay: results/routing_knobs.md
      - timewindow on the pit scenarios: results/timewindow.md
      - Team OPTW (TOPTW): results/toptw.md
      - The scale ladder: results/scale.md
      - The model loop: results/model.md
      - The model objective against OPTWIND: results/objective.md
      - A data budget: results/data.md
      - A loop calibration run, as stored: results/loop_calibration_sample/README.md
      - Teams against one rover: results/teams.md
      - Campaign engines: results/campaign.md
      - Onboard and the bus: results/onboard.md
  - Development: development.md
