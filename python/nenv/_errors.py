"""The exceptions and the warning class of nenv.

Every error nenv raises is a :class:`NenvError`; each subclass is also the built-in class a
caller would catch (``ValueError``, ``OSError``, ``NotImplementedError``). The message is the
one-line message the ``nenv`` command line prints after ``error:``.
"""


class NenvError(Exception):
    """Base class of every error raised by nenv."""


class ArgumentError(NenvError, ValueError):
    """A wrong argument: an unknown method, a bad option, an array of the wrong shape."""


class FormatError(NenvError, ValueError):
    """A file that could be read but holds something wrong (corrupt, unsupported, NaN pixels)."""


class FileError(NenvError, OSError):
    """A file that could not be read or written (the message names it and the cause)."""


class UnsupportedError(NenvError, NotImplementedError):
    """An operation the method does not offer (``invert`` of ``alias``)."""


class ModelError(NenvError):
    """A trained model that failed to load or run (its golden vectors included)."""


class SetupError(NenvError, FileNotFoundError):
    """A file of the project's set-up that is missing (ONNX Runtime, the trainer's sources)."""


class NenvWarning(UserWarning):
    """What the command line prints as ``warning:`` (replaced pixels, a map without energy)."""
