"""Errors a user can cause. The CLI catches :class:`OfdpathError` once and exits with code 2."""


class OfdpathError(Exception):
    """Bad input: the message names the file or option and what is wrong (one line)."""

    exit_code = 2


class MeshError(OfdpathError):
    """A mesh file that cannot be machined as given."""


class ConfigError(OfdpathError):
    """An impossible option value (tool, scallop, feed, ...)."""


class FieldError(OfdpathError):
    """An orientation-field file that cannot be classified."""


class MachineError(OfdpathError):
    """A machine file that is missing or invalid, or an unreachable orientation."""


class ProgramError(OfdpathError):
    """A G-code program that cannot be read."""


class ControllerError(OfdpathError):
    """The controller a program is measured on is missing, fails to start or rejects the
    program (:mod:`ofdpath.check.controller`)."""
