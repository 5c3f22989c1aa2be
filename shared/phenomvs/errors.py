"""Exceptions that carry a message fit to show a user as it is."""


class PhenoMVSError(Exception):
    """Base of every error the core raises on bad input.

    ``str(error)`` is one line that says what is wrong, meant for a CLI's
    stderr or an HTTP 4xx body.
    """


class CloudFormatError(PhenoMVSError):
    """A point-cloud file cannot be read: unknown format, truncated, corrupt."""


class EmptyCloudError(PhenoMVSError):
    """A cloud holds no usable (finite) points, or too few for the task."""
