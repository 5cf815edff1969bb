"""Errors raised on bad input; each message names the offending field."""


class SceneError(ValueError):
    """A scene file (or scene dict) is malformed; the message names the file and field."""


class InputError(ValueError):
    """A configuration batch, observation or argument is malformed; the message names the field."""
