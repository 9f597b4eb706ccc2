"""Sweeps: a TOML grid of runs (`grid`), each run a `dreaming train` subprocess (`launch`)."""
