"""The one exception type for a user's mistake: the CLI prints it without a traceback."""


class UserError(Exception):
    """Bad input from a user: the message names the file, field or message and what was expected."""
