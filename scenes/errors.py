"""The one base class for errors caused by bad input (a spec, a file, an argument).

The CLI prints these as one clear line and exits with status 2; anything else
is a bug and keeps its traceback.
"""


class InputError(ValueError):
    """Bad input; the message names the file, field or view and what is wrong."""


class MissingFileError(InputError, FileNotFoundError):
    """An input file that does not exist (also a :class:`FileNotFoundError`, for callers that catch that)."""


class OutputError(InputError):
    """An output location that cannot be used (a folder, a device, a path under a file, no permission ...)."""
