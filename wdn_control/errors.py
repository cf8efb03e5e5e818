"""Exception types. Each also subclasses the matching built-in, as WNTR does."""

from __future__ import annotations


class WdnError(Exception):
    """Base of every error the tool reports to a user (exit code 2, no traceback)."""


class ConfigError(WdnError, ValueError):
    """A site configuration is wrong: names the file, the key and what was expected."""

    def __init__(self, path: object, key: str, message: str) -> None:
        self.path = str(path)
        self.key = key
        self.message = message
        super().__init__(f"{self.path}: [{key}] {message}")


class NetworkError(WdnError, ValueError):
    """An INP file cannot be read or run."""


class InputError(WdnError, ValueError):
    """A user-supplied data file (thresholds CSV, run folder, history) is wrong."""
