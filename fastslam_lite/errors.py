"""The errors a user's input can raise: each message names the parameter (or file and line) and what is allowed.

The command line turns both into exit status 2 before any work (:mod:`fastslam_lite.cli`).
"""


class ConfigError(ValueError):
    """A parameter outside what is allowed; the message names the parameter, its value and the range."""


class MapFormatError(ValueError):
    """A map file that does not follow the ``kind,x,y`` format; the message names file and line."""


class DatasetError(ConfigError):
    """A data set folder or file that cannot be read as documented (missing file, wrong columns, time
    order) or a loader parameter outside what is allowed; the message names the file or parameter."""
