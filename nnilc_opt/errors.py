"""Exception types of nnilc_opt.

Every error raised on bad input is one of these, and its message names the
offending field and the expected value. They all derive from
:class:`NnilcError`, so ``except NnilcError`` catches every input problem the
toolkit reports on purpose.
"""

from __future__ import annotations

__all__ = [
    "NnilcError",
    "ParameterError",
    "SignalError",
    "SamplingTimeError",
    "ConfigError",
    "SolverError",
    "InfeasibleError",
    "SafetyError",
    "LogFormatError",
    "ModelFileError",
    "StabilityConfigError",
    "MissingExtraError",
]


class NnilcError(Exception):
    """Base class of every error nnilc_opt raises on purpose."""


class ParameterError(NnilcError, ValueError):
    """A physical or numerical parameter is out of its admissible range."""


class SignalError(NnilcError, ValueError):
    """A signal is non-finite, of the wrong shape, or of mismatched length."""


class SamplingTimeError(NnilcError, ValueError):
    """A sampling time does not match the model it is used with."""


class ConfigError(NnilcError, ValueError):
    """A configuration file or settings object is invalid."""


class SolverError(NnilcError, RuntimeError):
    """A numerical solver failed or returned an unusable answer."""


class InfeasibleError(SolverError):
    """A constrained problem has no feasible point."""


class SafetyError(NnilcError, RuntimeError):
    """A command would leave the configured actuator limits."""


class LogFormatError(NnilcError, ValueError):
    """A rig log is malformed; the message names file, trial and field."""


class ModelFileError(NnilcError, ValueError):
    """A saved model file is corrupt or does not match what is expected."""


class StabilityConfigError(ConfigError):
    """A loop handed to the stability check is ill-posed (unstable Q, β ≤ 0, ...)."""


class MissingExtraError(NnilcError, ImportError):
    """An optional dependency is not installed; the message names the extra that provides it."""
