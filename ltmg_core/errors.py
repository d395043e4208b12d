"""Exceptions raised by ltmg_core, each with a message a user can act on."""

from __future__ import annotations


class LtmgError(Exception):
    """Base class of every error ltmg_core raises on purpose."""


class MeshError(LtmgError, ValueError):
    """A mesh file or array cannot be used (unreadable, empty, NaN coordinates, no faces...)."""


class LandmarkFileError(LtmgError, ValueError):
    """A landmark file cannot be read or does not fit the mesh it is meant for."""


class TransferError(LtmgError, RuntimeError):
    """A landmark or a whole target could not be transferred (e.g. no usable feature points)."""


class Cancelled(LtmgError):
    """The caller asked a running computation to stop."""
