"""dreaming_cli/agent"""
