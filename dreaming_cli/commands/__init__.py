"""Click subcommands, one module each."""
