"""Exceptions with a one-line message; ``cli`` maps them to exit codes."""


class InputError(ValueError):
    """Bad input: a malformed file, an impossible parameter (exit code 2)."""


class ConvergenceError(RuntimeError):
    """A solver did not reach its tolerance (exit code 3).

    ``result`` holds the :class:`~agf_net.solvers.result.MinimizeResult` reached.
    """

    def __init__(self, message, result=None):
        super().__init__(message)
        self.result = result
