"""dreaming_cli/envs"""
