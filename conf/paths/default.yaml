# One root for every artifact; LFCC_ROOT overrides the default ./lfcc-out.
root: ${oc.env:LFCC_ROOT,./lfcc-out}
scenes: ${.root}/scenes
groundtruth: ${.root}/groundtruth
dataset: ${.root}/dataset
checkpoints: ${.root}/checkpoints
eval: ${.root}/eval
reports: ${.root}/reports
rollouts: ${.root}/rollouts
estimates: ${.root}/estimates
mlruns: ${.root}/mlruns
runs: ${.root}/runs
