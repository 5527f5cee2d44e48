# lfcc report: Table 1 / 2 (Markdown, LaTeX) from the evaluated runs in MLflow, and the
# accuracy-cost plot (`lfcc report +sweep=accuracy_cost` runs the sweep first).
defaults:
  - schema_report
  - common
  - scene: default
  - solver: default
  - dataset: default
  - _self_
