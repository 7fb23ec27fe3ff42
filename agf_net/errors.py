"""Exceptions with a one-line message; ``cli`` maps them to exit codes."""


class InputError(ValueError):
    """Bad input: a malformed file, an impossible parameter (exit code 2)."""


class TargetError(InputError):
    """``run.n_target`` beyond what the system has: ``available`` disks described by ``what``
    (e.g. "disks", "active disks"), so that a command can say it in its own terms."""

    def __init__(self, message, available: int, what: str):
        super().__init__(message)
        self.available = int(available)
        self.what = what


class ConvergenceError(RuntimeError):
    """A solver did not reach its tolerance (exit code 3).

    ``result`` holds the :class:`~agf_net.solvers.result.MinimizeResult` reached.
    """

    def __init__(self, message, result=None):
        super().__init__(message)
        self.result = result
