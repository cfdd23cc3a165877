"""Errors of the recording subsystem."""

from tactar.errors import InputError, TactarError


class RecordingError(TactarError):
    """The recorder could not write an episode (disk full, unwritable folder, ...)."""


class BadRecordingError(InputError):
    """An MCAP file is not a readable tactar episode (truncated, corrupt, wrong content)."""


class OutputExistsError(TactarError, FileExistsError):
    """The output path exists and replacing it was not asked for."""
