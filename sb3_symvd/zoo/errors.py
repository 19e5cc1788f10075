"""The error raised for bad zoo input (configuration, teacher spec, search space), before anything is built."""


class ZooConfigError(ValueError):
    """Bad input to a zoo run, found before any environment or model is built; the message says what to fix."""
