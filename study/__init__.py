"""study: the pipeline and the experiments: CLI, evaluation, the paper study, sweeps (issue 6)."""
