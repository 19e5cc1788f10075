"""The errors of a zoo run: bad input found before anything is built, and a job that ran but produced nothing."""


class ZooConfigError(ValueError):
    """Bad input to a zoo run, found before any environment or model is built; the message says what to fix."""


class ZooRunError(RuntimeError):
    """The zoo job ran and failed (e.g. no optimisation trial completed); the command exits non-zero."""
