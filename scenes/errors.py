"""Error classes for bad input (docs/conventions.md: exit code 2, message names file, table and key)."""

from __future__ import annotations

__all__ = ["StellarframeInputError", "SceneError", "DataError"]


class StellarframeInputError(ValueError):
    """Base class of every error caused by the user's input (the CLI exits with code 2)."""


class SceneError(StellarframeInputError):
    """A scene file or an override is wrong.

    Parameters
    ----------
    message : str
        What is wrong and what is expected.
    file : str, optional
        The scene file (or ``"--set"`` for a command-line override).
    table : str, optional
        The TOML table, e.g. ``"camera"`` or ``"camera.distortion"``.
    key : str, optional
        The key inside that table.
    """

    def __init__(self, message: str, *, file: str | None = None, table: str | None = None,
                 key: str | None = None):
        self.file = file
        self.table = table
        self.key = key
        self.detail = message
        where = []
        if file:
            where.append(str(file))
        if table and key:
            where.append(f"[{table}] {key}")
        elif table:
            where.append(f"[{table}]")
        elif key:
            where.append(key)
        prefix = ": ".join(where)
        super().__init__(f"{prefix}: {message}" if prefix else message)


class DataError(StellarframeInputError):
    """An input data file (image, table, catalog) is missing, corrupt or unusable."""


class IncompleteRunError(RuntimeError):
    """A resumable run that stopped before its end (a tile, a batch that did not finish): the command says so
    in one line and exits 3; rerunning it resumes."""
