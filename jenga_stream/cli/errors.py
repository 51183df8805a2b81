"""The error a command reports as one line (exit status 2)."""


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit status 2."""
