"""Errors the simulator reports to its user as one line."""


class UserError(Exception):
    """Bad input the user can fix (file, field, value); the CLI prints it without a traceback."""
