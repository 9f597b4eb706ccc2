"""Research diagnostics: what a checkpoint or a run does, beyond its score (not speed or memory: benchmarks/)."""
