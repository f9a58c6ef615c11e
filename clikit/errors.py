"""The error a user can fix (a leaf: both programs raise it, their command lines print it)."""


class UserError(Exception):
    """Bad input the user can fix (file, field, value); the CLI prints it as one line, without a traceback."""
