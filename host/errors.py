"""User-facing errors of the host: each carries one line that names the problem and the fix."""

__all__ = ["R4Error", "PlantError", "ContractError", "ConfigError", "RunError"]


class R4Error(Exception):
    """Base of every error the ``r4`` command reports as one line (no traceback)."""


class PlantError(R4Error):
    """An FMU that cannot be loaded, instantiated or stepped."""


class ContractError(PlantError):
    """An FMU that does not offer the variables of shared/spec/PLANT_CONTRACT.md."""


class ConfigError(R4Error):
    """A bad option, parameter name or value."""


class RunError(R4Error):
    """A run that stopped before its end; ``result`` holds what was recorded until then."""

    def __init__(self, message, result=None):
        super().__init__(message)
        self.result = result
