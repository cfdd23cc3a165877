"""Domain errors. The CLI turns these into one readable line and a non-zero exit code."""


class TactarError(Exception):
    """Base of every error tactar raises on purpose."""


class ConfigError(TactarError):
    """A configuration file or option is wrong; the message says how to fix it."""


class InputError(TactarError):
    """Input data (an image, a video, a message) is malformed."""


class SourceDisconnected(TactarError):
    """A camera or other live source stopped delivering frames."""


class GridMismatchError(InputError):
    """The markers found do not form the grid the sensor profile declares."""
