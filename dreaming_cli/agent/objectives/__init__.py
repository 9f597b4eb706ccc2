"""Representation objectives, one module each, named after its `--method`: `dreaming`,
`dreamer` (reconstruction), `dreamer_nce` (state-model NCE); `base` is their contract, `terms`
the loss terms they share, `registry` what the rest of the code knows of them."""
