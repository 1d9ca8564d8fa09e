"""The exception types the command line turns into a one-line message and an exit code."""


class InputError(ValueError):
    """Bad user input: names the file or field, the value, and what is allowed (exit code 2)."""


class SimulationError(RuntimeError):
    """A run that cannot go on, such as a plant whose integration fails (exit code 1)."""
