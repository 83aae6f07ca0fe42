"""The package's exceptions: each subclasses the built-in it refines."""

from __future__ import annotations


class DevaError(Exception):
    """Base of every error raised on purpose by deva_ros."""


class ConfigError(DevaError, ValueError):
    """A parameter, YAML file or override is invalid; the message names the key."""


class SimulationError(DevaError, RuntimeError):
    """The numerical integration failed (e.g. the implicit solve did not converge)."""


class BagError(DevaError, OSError):
    """A bag cannot be written or read (exists already, corrupt, truncated, missing topics)."""


class ProcessError(DevaError, RuntimeError):
    """A process a host started failed (exited early, did not finish in time)."""


class IdentificationError(DevaError, RuntimeError):
    """An identification gave no usable answer (no convergence, estimates outside the model)."""
