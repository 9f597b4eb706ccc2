"""Reading finished (or running) run directories: the results table and the learning curves."""
