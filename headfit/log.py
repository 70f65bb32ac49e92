"""The package logger and its CLI set-up."""

from __future__ import annotations

import logging
from pathlib import Path

LOGGER_NAME = "headfit"


def get_logger() -> logging.Logger:
    return logging.getLogger(LOGGER_NAME)


def configure(verbosity: int = 0, log_file: Path | None = None) -> None:
    """Log to stderr (and to `log_file` if given). Called once, by the CLI only."""
    level = logging.DEBUG if verbosity > 0 else logging.INFO
    logger = get_logger()
    logger.setLevel(level)
    logger.handlers.clear()
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s")
    handler: logging.Handler = logging.StreamHandler()
    handler.setFormatter(fmt)
    logger.addHandler(handler)
    if log_file is not None:
        log_file.parent.mkdir(parents=True, exist_ok=True)
        fh = logging.FileHandler(log_file)
        fh.setFormatter(fmt)
        logger.addHandler(fh)
    logger.propagate = False
