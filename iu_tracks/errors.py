"""The exception hierarchy of iu-tracks: every failure a user can cause is one of these."""

from __future__ import annotations


class IuTracksError(Exception):
    """Base of every error iu-tracks raises on purpose (exit status 1 on the command line)."""


class UsageError(IuTracksError):
    """A command was called with arguments that cannot work (exit status 2)."""


class InputError(IuTracksError):
    """An input file or value is malformed: names the value, where it came from and what was expected."""


class ConfigError(InputError):
    """A profile, rule set or layout file is invalid: names the file and the key."""


class GeometryError(IuTracksError):
    """A transform or sensor model cannot be built or applied (singular matrix, ray misses ground...)."""


class StoreError(IuTracksError):
    """The store is missing, of the wrong version, or cannot be opened."""


class LockedError(StoreError):
    """Another writer holds the store's writer lock; the message names the holder."""


class MissingDependencyError(IuTracksError):
    """An optional package or a DuckDB extension wheel is not installed; names what to install."""
