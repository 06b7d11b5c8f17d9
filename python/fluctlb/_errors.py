"""The fluctlb exception tree; the native module raises these (one mapping, src/python)."""


class FluctlbError(Exception):
    """Base class of every fluctlb error."""


class ParameterError(FluctlbError, ValueError):
    """A parameter outside its valid range; the message names it, its value and the range."""


class UnstableError(FluctlbError):
    """The simulation went unstable; ``step`` is the step at which it was detected."""

    def __init__(self, message: str, step: int):
        super().__init__(message)
        self.step = step


class ConfigError(FluctlbError):
    """A configuration could not be read or parsed."""


class FluctlbIOError(FluctlbError, OSError):
    """File output failed."""


class BusyError(FluctlbError, RuntimeError):
    """The object is in use by another thread (a ``step()`` or ``run()`` with the GIL released)."""


class InternalError(FluctlbError, RuntimeError):
    """A bug in fluctlb caught at a language boundary; please report it."""
