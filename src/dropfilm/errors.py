"""Errors that mean "the user's input is wrong" (the CLI prints one line, exits 2)."""


class InputError(Exception):
    """Bad input: a missing file, a malformed film.toml or CSV, too few frames.

    The message is one line that names the file (and key or column) at fault.
    """


class ConfigError(InputError):
    """film.toml is missing, malformed or inconsistent."""


def why_missing(path, what: str = "file") -> str:
    """Why ``path`` (which does not exist as far as ``Path.exists`` says) cannot be used, for a message:
    "a symlink loop", "a broken symlink (to ...)", "permission denied on ...", else "no such <what>"."""
    import errno
    import os
    try:
        os.stat(path)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            return f"a symlink loop ({exc.strerror})"
        if exc.errno == errno.EACCES:
            return f"cannot be reached ({exc.strerror})"
        if os.path.islink(path):
            return f"a broken symlink (to {os.readlink(path)})"
        if exc.errno == errno.ENOTDIR:
            return f"no such {what} (a part of the path is a file)"
        return f"no such {what}"
    return f"no such {what}"


def check_distinct(paths, what: str, prefix: str = "") -> None:
    """Raise :class:`InputError` if two of ``paths`` are the same file or folder (``what``: "film",
    "trajectory"): it would be pooled twice."""
    from pathlib import Path
    seen: dict = {}
    for p in paths:
        try:
            key = Path(p).resolve()
        except (RuntimeError, OSError):      # (Python < 3.13 raises RuntimeError on a symlink loop)
            raise InputError(f"{prefix}{p}: {why_missing(p, what)}") from None
        if key in seen:
            raise InputError(f"{prefix}{seen[key]} and {p} are the same {what} (it would be pooled twice)")
        seen[key] = p


def message_line(exc: BaseException) -> str:
    """An exception's message as one line: its last non-empty line (OpenCV's errors end with the reason),
    whitespace collapsed; the exception's type name where it has no message."""
    lines = [ln for ln in str(exc).splitlines() if ln.strip()]
    return " ".join(lines[-1].split()) if lines else type(exc).__name__
