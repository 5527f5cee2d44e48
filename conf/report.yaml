# lfcc report: tables and plots from the tracked runs.
defaults:
  - schema_report
  - common
  - _self_

stage: report
sweep: null
