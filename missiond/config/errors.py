"""The one error a configuration problem raises: it names the key path and what is allowed.

`ConfigError` is defined in `missiond.errors` (the builders below the config package raise it too) and
exported here, where a reader of the config looks for it.
"""

from __future__ import annotations

from missiond.errors import ConfigError
from missiond.options import InvalidOptionError

__all__ = ["ConfigError", "InvalidFieldError"]

InvalidFieldError = InvalidOptionError
"""The options' own error: a `__post_init__` names the field, the loader adds the table's path."""
