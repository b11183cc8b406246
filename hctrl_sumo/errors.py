"""Exception classes for a user's mistakes.

Every error a user can cause (a bad file, key or value) is a subclass of :class:`HctrlError`. The CLI prints
its message as one line on stderr and exits with status 2; anything else is a bug and keeps its traceback,
except :class:`EnvironmentCrash`, a bug inside an environment's own process, and :class:`SimulatorFault`, SUMO
refusing or failing on valid input, which the CLI reports as one line naming the cause (exit status 1).
"""


class HctrlError(Exception):
    """Base class: a problem with the user's input, reported as one line."""


class MapError(HctrlError):
    """A Lanelet2 map that is missing, malformed, or cannot be converted."""


class TrackFileError(HctrlError):
    """An INTERACTION track file that is missing or malformed."""


class ScenarioError(HctrlError):
    """An unknown scenario or a malformed scenario spec."""


class SpecError(HctrlError):
    """A malformed TOML spec (controller bank, training run, ...)."""


class ControllerError(HctrlError):
    """A bank member's controller that cannot be found or built, or that does not keep the ``Controller`` contract."""


class ConfigError(HctrlError):
    """A bad environment config key or value."""


class SimulationError(HctrlError):
    """SUMO failed, or was asked for something it cannot do."""


class OutputError(HctrlError):
    """An output path that cannot be written: a file where a folder must go, or the other way round."""


class PolicyError(HctrlError):
    """An unknown policy name, a missing model, or a model that does not fit the environment."""


class EnvironmentCrash(RuntimeError):
    """An unexpected exception (a bug, not a user's mistake) inside an environment's child process.

    Its message is one line: the exception and where it was raised. Its attribute ``child_traceback`` holds the
    child's full traceback.
    """

    def __init__(self, message: str, child_traceback: str) -> None:
        super().__init__(f"environment process failed: {message}")
        self.message, self.child_traceback = message, child_traceback

    def __reduce__(self) -> tuple[type, tuple[str, str]]:  # pickled whole (from a Ray actor to the driver)
        return type(self), (self.message, self.child_traceback)


class SimulatorFault(RuntimeError):
    """SUMO refused or failed on valid input (a ``TraCIException`` or ``FatalTraCIError``): a defect, not a user's
    mistake. Its message is one line naming the vehicle, the recording and the frame where known, and SUMO's own
    message; the CLI prints it and exits with status 1."""
