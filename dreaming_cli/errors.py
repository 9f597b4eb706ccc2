"""Errors the user caused. The CLI prints their message as one line and exits with code 2."""


class UserError(Exception):
    """Bad input: an unknown name, a bad value, a missing or foreign file."""


class UnknownTaskError(UserError):
    pass


class CheckpointError(UserError):
    pass


class ConfigError(UserError):
    pass


class GLUnavailableError(UserError):
    pass
