"""Errors that mean "the user's input is wrong" (the CLI prints one line, exits 2)."""


class InputError(Exception):
    """Bad input: a missing file, a malformed film.toml or CSV, too few frames.

    The message is one line that names the file (and key or column) at fault.
    """


class ConfigError(InputError):
    """film.toml is missing, malformed or inconsistent."""
