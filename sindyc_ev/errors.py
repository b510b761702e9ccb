"""Every exception sindyc-ev raises on purpose, in one module.

All derive from :class:`SindycEvError`, so a program (and the ``sindyc-ev``
command, which catches it once in ``main``) can tell "the input or the problem
is wrong, the message says how to fix it" from a bug. Each class also derives
from the built-in exception an older ``except`` clause expects — ``ValueError``
for bad input, ``RuntimeError`` for a solver that did not deliver — as
scikit-learn's ``NotFittedError(ValueError, AttributeError)`` does.

Examples
--------
>>> from sindyc_ev.errors import SindycEvError, IdentificationError
>>> issubclass(IdentificationError, SindycEvError) and issubclass(IdentificationError, ValueError)
True
"""

from __future__ import annotations

__all__ = [
    "SindycEvError",
    "ParameterError",
    "ConfigError",
    "SystemDefinitionError",
    "DataError",
    "CycleError",
    "MissingFileError",
    "IdentificationError",
    "NoValidModelError",
    "SimulationError",
    "BatteryPowerError",
    "PlannerError",
    "InfeasibleRequestError",
    "SolverInfeasibleError",
    "SolverLimitError",
    "SolverFailedError",
    "ComplementarityError",
    "ControllerError",
    "OutputExistsError",
    "UsageError",
    "InjectedFault",
]


class SindycEvError(Exception):
    """Base class of every error sindyc-ev raises on purpose; the message says what to fix."""


# -- bad input -----------------------------------------------------------------------------
class ParameterError(SindycEvError, ValueError):
    """A parameter or setting (a frozen dataclass field) has an invalid value."""


class ConfigError(ParameterError):
    """A configuration file or value that cannot be used; the message names the key."""


class SystemDefinitionError(SindycEvError, ValueError):
    """A :class:`~sindyc_ev.system.System` is ill-defined, or a name does not exist in it."""


class DataError(SindycEvError, ValueError):
    """Data (arrays, CSV files, trajectories, datasets) are malformed."""


class CycleError(DataError):
    """A drive cycle is missing or malformed; the message says how to fix it."""


class MissingFileError(SindycEvError, FileNotFoundError):
    """A file the user named does not exist (or is not a file)."""


class IdentificationError(SindycEvError, ValueError):
    """Data, fit or surrogate file is unusable for identification; the message says why."""


class NoValidModelError(IdentificationError):
    """Every candidate of a threshold sweep diverged (or lost an equation) on validation: a result
    judged bad, not bad input (``identify`` exits 1 on it, as on a model that fails its guard)."""


# -- simulation ----------------------------------------------------------------------------
class SimulationError(SindycEvError, RuntimeError):
    """A simulation could not continue (non-finite state, integrator failure)."""


class BatteryPowerError(SindycEvError, ValueError):
    """The demanded battery power exceeds what the cell can deliver, V_oc²/(4R)."""


# -- optimal control -----------------------------------------------------------------------
class PlannerError(SindycEvError, RuntimeError):
    """The planner could not return a valid plan.

    Attributes
    ----------
    status : str or None
        IPOPT's ``return_status`` (None for checks made before solving).
    iterations : int or None
    """

    def __init__(self, message: str, status: str | None = None, iterations: int | None = None):
        super().__init__(message)
        self.status = status
        self.iterations = iterations


class InfeasibleRequestError(PlannerError, ValueError):
    """The request is infeasible before any solve (the message names the constraint)."""


class SolverInfeasibleError(PlannerError):
    """IPOPT converged to a point of local infeasibility."""


class SolverLimitError(PlannerError):
    """IPOPT stopped at its iteration or time limit."""


class SolverFailedError(PlannerError):
    """IPOPT failed otherwise (restoration failure, invalid numbers, step computation, ...)."""


class ComplementarityError(PlannerError):
    """The returned plan accelerates and brakes at once beyond ``complementarity_tol_n``."""


class ControllerError(SindycEvError, RuntimeError):
    """A controller was used outside its lifecycle, or cannot use the model it was given."""


class InjectedFault(SindycEvError, RuntimeError):
    """Raised in place of a controller step that a fault schedule makes fail (never escapes a closed loop)."""


# -- output and command line ---------------------------------------------------------------
class OutputExistsError(SindycEvError, FileExistsError):
    """The output folder exists already and ``force`` was not given, or cannot be written."""


class UsageError(SindycEvError, ValueError):
    """A command-line argument or a combination of them cannot be used."""
