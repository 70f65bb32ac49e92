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


class Progress:
    """`done/total` and the elapsed time of a long loop, logged at most every
    `every_s` seconds (and at the end), so a long job's log shows where it is.
    Thread-safe: `step()` may be called from worker threads."""

    def __init__(self, what: str, total: int, every_s: float = 10.0) -> None:
        import threading
        import time

        self.what, self.total, self.every_s = what, total, every_s
        self.done = 0
        self._clock = time.perf_counter
        self._t0 = self._last = self._clock()
        self._lock = threading.Lock()

    def step(self, n: int = 1) -> None:
        with self._lock:
            self.done += n
            now = self._clock()
            if self.done >= self.total or now - self._last >= self.every_s:
                self._last = now
                get_logger().info(
                    "%s: %d/%d, %.0f s", self.what, self.done, self.total, now - self._t0
                )
