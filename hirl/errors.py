"""hirl's user-facing errors: each says what was wrong, where (file, key) and how to fix it."""

from __future__ import annotations


class HirlError(Exception):
    """Base class of the errors a user can cause; the CLI prints these without a traceback."""


class DemoFileError(HirlError):
    """A demonstration file that cannot be used, naming the file, the demo, the key and the fix."""

    def __init__(self, path: object, problem: str, *, demo: str | None = None, key: str | None = None,
                 fix: str | None = None):
        where = str(path)
        if demo is not None:
            where += f", demo {demo!r}"
        if key is not None:
            where += f", key {key!r}"
        msg = f"{where}: {problem}"
        if fix:
            msg += f" (fix: {fix})"
        super().__init__(msg)
        self.path, self.demo, self.key, self.fix = str(path), demo, key, fix
        self.problem = problem

    def __reduce__(self) -> tuple:  # picklable (a sweep's trial sends its error to the driver)
        return (_demo_file_error, (self.path, self.problem, self.demo, self.key, self.fix))


def _demo_file_error(path: str, problem: str, demo: str | None, key: str | None, fix: str | None) -> DemoFileError:
    return DemoFileError(path, problem, demo=demo, key=key, fix=fix)


class CheckpointError(HirlError):
    """A checkpoint or option library that cannot be loaded (corrupt, foreign, newer, mismatched)."""


class ConfigError(HirlError):
    """A configuration with an unknown key or a value out of range."""


class NonFiniteError(HirlError):
    """A NaN or inf in an observation, reward or loss; names the component and the step."""


class Interrupted(HirlError):
    """A run stopped by SIGINT / SIGTERM after writing its checkpoint; the message says how to continue."""
