"""Errors raised by apf3d. Every error derives from :class:`Apf3dError`."""

from __future__ import annotations


class Apf3dError(Exception):
    """Base class of every error apf3d raises on purpose."""


class InvalidParameter(Apf3dError, ValueError):
    """An argument or option has a wrong type, shape or value."""


class DimensionMismatch(InvalidParameter):
    """An array has the wrong length or shape."""


class RobotNotFound(Apf3dError, KeyError):
    """An unknown robot name; the message lists the valid names."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class FrameNotFound(Apf3dError, KeyError):
    """An unknown frame or joint name; the message lists the valid names."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class SceneError(Apf3dError, ValueError):
    """A scene or problem file is invalid: names the file, the key and the reason."""

    def __init__(self, file: str | None, key: str | None, reason: str) -> None:
        self.file = file
        self.key = key
        self.reason = reason
        where = file or "<scene>"
        super().__init__(f"{where}: {key}: {reason}" if key else f"{where}: {reason}")


class EndpointInCollision(SceneError):
    """The start or the goal configuration collides: names the link and the obstacle (or the
    other link). Catch it for either; :class:`StartInCollision` and :class:`GoalInCollision`
    tell them apart."""


class StartInCollision(EndpointInCollision):
    """The start configuration collides: names the link and the obstacle."""


class GoalInCollision(EndpointInCollision):
    """The (joint) goal configuration collides: names the link and the obstacle."""
