"""The CLI's user-error type."""


class CLIError(Exception):
    """A user error: printed as one line, exit status 2."""
