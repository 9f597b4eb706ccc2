"""dreaming_cli/training"""
