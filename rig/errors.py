"""Errors the bench layer raises for user mistakes (bad paths, bad configs)."""


class UserError(Exception):
    """A problem the user can fix; the CLI prints it as one line and exits with code 2."""


class RecorderError(Exception):
    """The recorder could not write or read a session file."""
