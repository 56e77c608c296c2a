"""The small family of errors a user can cause (bad rig, trace, parameter).

Each names the file, field and value at fault.  The command line turns them
into a one-line message and exit status 2; any other exception is a bug.
"""


class BenchError(Exception):
    """Base of every user-facing error of the bench and the FMUs."""


class RigError(BenchError):
    """A rig file that cannot be read: unknown key, missing section, bad value."""


class ParameterError(BenchError):
    """A parameter value outside what the model can run with."""


class TraceError(BenchError):
    """A recorded trace that does not follow the exchange format."""


class ScenarioError(BenchError):
    """An unknown or malformed scenario."""
