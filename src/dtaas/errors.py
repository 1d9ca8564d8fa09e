"""The one exception type the command line turns into a one-line message and exit code 2."""


class InputError(ValueError):
    """Bad user input: names the file or field, the value, and what is allowed."""
