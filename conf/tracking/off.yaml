# No MLflow run (quick local checks).
enabled: false
uri: null
experiment: lfcc
run_name: null
metric_batch: 200
