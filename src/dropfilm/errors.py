"""Errors that mean "the user's input is wrong" (the CLI prints one line, exits 2)."""

from __future__ import annotations

from pathlib import Path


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


def read_text(path: Path, error: type = InputError, missing: str | None = None) -> str:
    """The UTF-8 text of ``path`` (a leading BOM dropped: a spreadsheet's "CSV UTF-8" starts with one),
    or ``error`` in one line: ``missing`` (default :func:`why_missing`'s words) when there is no such
    file, else why it cannot be read."""
    try:
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise error(f"{path}: {missing or why_missing(path)}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: cannot read (not UTF-8 text)") from None
    except OSError as exc:               # (a symlink loop, a folder, no permission: the system's reason)
        raise error(f"{path}: cannot read ({exc.strerror or exc.__class__.__name__})") from None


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
