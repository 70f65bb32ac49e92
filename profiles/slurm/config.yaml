# Cluster execution through Snakemake's SLURM executor plugin
# (snakemake-executor-plugin-slurm, pinned in requirements.txt):
#   snakemake --profile profiles/slurm
# Every rule declares its own threads, mem_mb and runtime (minutes); those become
# sbatch's --cpus-per-task, --mem and --time. Only what depends on the cluster lives
# here. On your cluster, set the account and partition, e.g.
#   default-resources: [slurm_account=mylab, slurm_partition=cpu, mem_mb=2000, runtime=30]
# A cluster without accounting (no slurmdbd) needs
#   --slurm-no-account --slurm-status-command squeue
# and a MinJobAge of at least 120 s (make test-slurm runs such a cluster).
executor: slurm
jobs: 50
# the shared file system may show a job's outputs some seconds after it ends
latency-wait: 60
keep-going: true
rerun-incomplete: true
printshellcmds: false
show-failed-logs: true
# for rules that declare nothing (none of headfit's), so sbatch gets a sane request
default-resources:
  - mem_mb=2000
  - runtime=30
