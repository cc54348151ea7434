"""robosuite's start-up notices, silenced for hirl's commands and notebooks.

Importing robosuite 1.5 logs five warnings that concern robosuite's own set-up, not hirl's: no private macro
file (three lines), no ``robosuite_models`` package and no mink IK for the GR1 robot. hirl uses neither, and
needs no private macros. :func:`silence_startup_notices` adds a filter to robosuite's logger, by its name and
before robosuite is imported, that drops exactly those messages; every other warning and error still shows.
"""

from __future__ import annotations

import logging

ROBOSUITE_LOGGER = "robosuite_logs"
"""The name robosuite's ``DefaultLogger`` logs under (robosuite.utils.log_utils)."""

STARTUP_NOTICES = (
    "No private macro file found!",
    "It is recommended to use a private macro file",
    "To setup, run: python ",
    "Could not import robosuite_models.",
    "Could not load the mink-based whole-body IK.",
)
"""The start of each message that is dropped."""


class _StartupNotices(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(STARTUP_NOTICES)


def silence_startup_notices() -> None:
    """Drop robosuite's start-up notices (idempotent)."""
    logger = logging.getLogger(ROBOSUITE_LOGGER)
    if not any(isinstance(f, _StartupNotices) for f in logger.filters):
        logger.addFilter(_StartupNotices())
