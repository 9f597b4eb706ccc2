"""`python -m dreaming_cli ...`: the `dreaming` command (what `dreaming sweep` runs each run with)."""
from dreaming_cli.cli import main

main()
