"""Exceptions the engine raises for input it cannot use.

Each error names the field of the job that is wrong as a dotted path (``"path.frames[3].quat_wxyz"``)
so that the CLI can print it and the service can put it into an RFC 9457 problem.
"""

from __future__ import annotations


class InvalidJob(ValueError):
    """The job cannot be solved as given: a field is missing, malformed or inconsistent.

    Attributes:
        field: dotted path of the offending field in the job document ("" for the whole job).
        message: what is wrong, and where useful what is allowed.
    """

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.message = message


class RobotNotFound(InvalidJob):
    """A robot id that is not in the catalog; the message lists the known ids."""

    def __init__(self, robot_id: str, known: list[str], field: str = "robot.id") -> None:
        super().__init__(field, f"robot '{robot_id}' not found; known: {', '.join(sorted(known))}")
        self.robot_id = robot_id
        self.known = sorted(known)
