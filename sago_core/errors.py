"""Errors that the CLI and the app turn into one-line messages."""


class SagoError(Exception):
    """Base class: a problem with the user's input, reported without a traceback."""


class SceneFormatError(SagoError):
    """A scene file that cannot be read or written; the message names the file and the problem."""


class CameraError(SagoError):
    """An unreadable or invalid camera description."""


class PromptError(SagoError):
    """A prompt outside the image, on empty pixels, or degenerate."""


class ModelError(SagoError):
    """A model file that is missing or does not match any known interface."""


class ShapeError(ValueError):
    """An array argument with the wrong shape or dtype."""
