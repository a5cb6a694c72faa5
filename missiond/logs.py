"""One logging configuration for every process: readable text on a terminal, JSON lines for journald."""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from typing import Literal

from missiond.options import Options, option

LogFormat = Literal["text", "json"]
_RESERVED = set(vars(logging.makeLogRecord({}))) | {"message", "asctime"}

LogLevel = Literal["DEBUG", "INFO", "WARNING", "ERROR"]


@dataclass(frozen=True)
class LoggingOptions(Options):
    """Log level and format (`json` writes one JSON object a line, for journald)."""

    level: LogLevel = option("INFO", doc="the lowest level logged")
    format: LogFormat = option("text", doc="text, or json: one JSON object a line (journald)")


class JsonFormatter(logging.Formatter):
    """One JSON object a line: time, level, logger, message, and any `extra=` fields."""

    def format(self, record: logging.LogRecord) -> str:
        """The record as one JSON line."""
        entry: dict[str, object] = {
            "ts": round(record.created, 3),
            "level": record.levelname,
            "logger": record.name,
            "msg": record.getMessage(),
        }
        entry.update({k: v for k, v in vars(record).items() if k not in _RESERVED})
        if record.exc_info:
            entry["exc"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


def configure_logging(level: str | None = None, log_format: LogFormat | None = None) -> None:
    """Configure the `missiond` logger; `MISSIOND_LOG_LEVEL` / `MISSIOND_LOG_FORMAT` apply when unset."""
    level = (level or os.environ.get("MISSIOND_LOG_LEVEL") or "INFO").upper()
    chosen = log_format or os.environ.get("MISSIOND_LOG_FORMAT") or "text"
    handler = logging.StreamHandler(sys.stderr)
    if chosen == "json":
        handler.setFormatter(JsonFormatter())
    else:
        formatter = logging.Formatter(
            "%(asctime)s.%(msecs)03d %(levelname)-7s %(name)s: %(message)s", "%H:%M:%S"
        )
        formatter.converter = time.gmtime
        handler.setFormatter(formatter)
    root = logging.getLogger("missiond")
    root.handlers[:] = [handler]
    root.setLevel(level)
    root.propagate = False
