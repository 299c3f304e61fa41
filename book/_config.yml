# Jupyter Book 1 configuration. `ekf-course build` copies the executable chapters into
# book/chapters/ (generated, not committed) and builds with warnings as errors. See book/README.md.
title: "The Extended Kalman Filter"
author: "The EKF course contributors"
copyright: "2026"
logo: ""
only_build_toc_files: true
exclude_patterns: ["_build", "_vendor", "_templates", "node_modules", "chapters/downloads/*", "**.ipynb_checkpoints", "README.md"]

execute:
  execute_notebooks: cache
  timeout: 180
  allow_errors: false
  stderr_output: "warn"

html:
  # Without an icon, Chromium asks the server for /favicon.ico and logs the 404 as a console error.
  favicon: "_static/favicon.svg"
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
  # book/_ext/ekf_book/offline.py serves book/_vendor/ (made by `ekf-course setup`) as an extra static
  # path, switches sphinx-thebe off and strips the CDN stylesheet of matplotlib's animations.
  local_extensions:
    ekf_book: _ext
  # Merge the dictionaries below into Jupyter Book's own (html_theme_options) instead of replacing them.
  recursive_update: true
  config:
    # Two of the theme's components, redrawn for accessibility (see the comment in each file).
    templates_path: ["_templates"]
    # The theme's "download this page" button would offer the book form of the chapter (solutions
    # included); the lesson notebook is linked from the top of each chapter instead.
    html_theme_options:
      use_download_button: false
    # Paths below are relative to _static/, where the files of book/_vendor/ are copied.
    mathjax_path: "mathjax/tex-chtml.js"
    nb_ipywidgets_js:
      "requirejs/require.js": {}
      "html-manager/embed-amd.js": {}
    nb_render_markdown_format: myst
    nb_merge_streams: true
    suppress_warnings: ["mystnb.unknown_mime_type"]
    # Nothing links the page sources (search reads the built pages): don't ship them.
    html_copy_source: false
    html_show_sourcelink: false
    # pydata-sphinx-theme reads the default colour mode from the template context; without it a
    # first visit logs "Got invalid theme mode" as a console error.
    html_context:
      # Dark mode follows the system setting until the reader picks one (the theme remembers it).
      default_mode: auto
      # The header's Launch menu (book/_ext/ekf_book/launch.py, glossary.md "Running a chapter"): the
      # learner's own JupyterLab, and a JupyterHub when both of the next two are set (nbgitpuller).
      ekf_jupyterlab_url: "http://localhost:8888"
      ekf_jupyterhub_url: ""
      ekf_repository_url: ""
    # MathJax's menu puts every formula in the tab order (45 of the 64 Tab stops before chapter 0's
    # demo); a formula is not a control. Its menu still opens with a right click.
    mathjax3_config:
      options:
        menuOptions:
          settings:
            inTabOrder: false
