"""One error hierarchy for the package; every message names the offending value."""


class AttitudeMonitorError(Exception):
    """Base class of the package's errors."""


class ParameterError(AttitudeMonitorError, ValueError):
    """A parameter (noise model, formula, option) is invalid; the message names it."""


class InputError(AttitudeMonitorError, ValueError):
    """A sample cannot be integrated (stamp order, array shapes)."""


class BagError(AttitudeMonitorError):
    """A bag cannot be read or written; the message names the file and the problem."""
