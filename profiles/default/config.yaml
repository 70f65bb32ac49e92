# Local execution. Cluster settings live in their own profiles (profiles/slurm/).
cores: 2
keep-going: true
rerun-incomplete: true
printshellcmds: false
show-failed-logs: true
latency-wait: 5
