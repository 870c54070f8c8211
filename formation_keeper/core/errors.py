"""The one exception type for mistakes a user can make."""


class FormationKeeperError(ValueError):
    """Base class for errors caused by user input (parameters, files)."""


class ConfigError(FormationKeeperError):
    """
    A configuration value is invalid.

    The message always names the parameter and says what would be valid.
    """

    def __init__(self, parameter: str, message: str) -> None:
        self.parameter = parameter
        super().__init__(f'parameter {parameter!r}: {message}')
