"""MJCF models and textures of the custom tasks (installed as dreaming_cli.assets)."""
