"""dreaming_cli"""
