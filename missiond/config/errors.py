"""The one error a configuration problem raises: it names the key path and what is allowed."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration value, key or file is wrong; `str(error)` is a one-line message for the user."""

    def __init__(self, key: str, problem: str) -> None:
        self.key = key
        self.problem = problem
        super().__init__(f"{key}: {problem}" if key else problem)


class InvalidFieldError(ValueError):
    """Raised in a config dataclass's `__post_init__`: names the field so the loader can give its path."""

    def __init__(self, name: str, problem: str) -> None:
        self.name = name
        self.problem = problem
        super().__init__(f"{name}: {problem}")
