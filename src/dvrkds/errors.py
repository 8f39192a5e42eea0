"""Exceptions whose message is the one line a user sees (DESIGN.md section 8)."""


class DvrkdsError(Exception):
    """Base class: the message names the file, topic or field and what to do."""


class InputError(DvrkdsError, ValueError):
    """Bad user input: a file, topic or field that cannot be used as given."""


class CalibrationError(InputError):
    """A calibration file that is missing a field or holds inconsistent values."""


class JointLimitError(InputError):
    """A joint command outside the arm's limits."""


class UnreachableError(DvrkdsError):
    """A Cartesian target that inverse kinematics cannot reach."""
