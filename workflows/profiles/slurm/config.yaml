# Snakemake 7 profile: submit every job of workflows/Snakefile to Slurm with Snakemake's built-in executor.
#   USER=$(id -un) snakemake -s workflows/Snakefile --profile workflows/profiles/slurm --config workflow=... shards=N
# Give per-rule sizes with set-resources (rules: once, shard, merge, after), e.g. the trainer:
#   set-resources: ["after:mem_mb=64000", "after:runtime=10080"]
slurm: true
jobs: 200
# Snakemake 7.21 resets any value above 1 to one status check per 33 s under --slurm.
max-status-checks-per-second: 1
default-resources: ["mem_mb=4000", "runtime=1440"]
latency-wait: 60
keep-going: true
rerun-incomplete: true
printshellcmds: true
