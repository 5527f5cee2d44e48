target: ops
sizes: [2000, 8000, 20000]
repeats: 5
warmup: 1
with_open3d: true
with_reference: true
output: ${paths.reports}/bench
