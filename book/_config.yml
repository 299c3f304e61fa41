# Jupyter Book 1 configuration. `ekf-course build` copies the executable chapters into
# book/chapters/ (generated, not committed) and builds with warnings as errors.
title: "The Extended Kalman Filter"
author: "The EKF course contributors"
copyright: "2026"
logo: ""
only_build_toc_files: true
exclude_patterns: ["_build", "chapters/downloads/*", "**.ipynb_checkpoints", "node_modules"]

execute:
  execute_notebooks: cache
  timeout: 180
  allow_errors: false
  stderr_output: "warn"

html:
  use_repository_button: false
  use_issues_button: false
  use_edit_page_button: false
  use_download_button: false
  home_page_in_navbar: true

launch_buttons:
  notebook_interface: "classic"
  thebe: false

parse:
  myst_enable_extensions:
    - amsmath
    - dollarmath
    - colon_fence
    - deflist

sphinx:
  config:
    nb_code_prompt_show: "Show solution"
    nb_code_prompt_hide: "Hide solution"
    nb_render_markdown_format: myst
    nb_merge_streams: true
    suppress_warnings: ["mystnb.unknown_mime_type"]
