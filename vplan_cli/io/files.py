"""Atomic writes and validated reads of the JSON files of every stage."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, TypeVar

from pydantic import BaseModel, ValidationError

from vplan_cli.errors import InputError, StageError

M = TypeVar("M", bound=BaseModel)


def describe_validation_error(err: ValidationError) -> str:
    """One line naming the first offending field and what is wrong with it."""
    first = err.errors()[0]
    loc = ".".join(str(part) for part in first["loc"]) or "<root>"
    more = f" (and {err.error_count() - 1} more)" if err.error_count() > 1 else ""
    return f"{loc}: {first['msg']}{more}"


def read_model(path: Path, model: type[M]) -> M:
    """Read and validate a JSON file; every problem is an :class:`InputError` naming the file."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("no such file", path) from None
    except IsADirectoryError:
        raise InputError("is a directory, expected a JSON file", path) from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"cannot read: {err}", path) from None
    try:
        raw = json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as err:
        msg = f"not valid JSON: {err.msg} at line {err.lineno} column {err.colno}"
        raise InputError(msg, path) from None
    except ValueError as err:
        raise InputError(str(err), path) from None
    try:
        return model.model_validate(raw)
    except ValidationError as err:
        raise InputError(describe_validation_error(err), path) from None


def _reject_constant(name: str) -> float:
    msg = f"non-finite number {name} is not allowed"
    raise ValueError(msg)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextmanager
def atomic_output(path: Path, mode: str = "w") -> Iterator[IO[str]]:
    """Open a temporary file beside ``path``; rename it over ``path`` only on success."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, encoding="utf-8", newline="") as handle:
            yield handle
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


@contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (file or directory) renamed over it on success.

    For writers that want a path rather than a handle (bag writers, image encoders).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent)) / path.name
    try:
        yield tmp
        if path.is_dir() and not path.is_symlink():
            import shutil

            shutil.rmtree(path)
        os.replace(tmp, path)
    finally:
        import shutil

        shutil.rmtree(tmp.parent, ignore_errors=True)


def write_model(path: Path, obj: BaseModel) -> None:
    """Write a model as indented JSON, atomically."""
    try:
        with atomic_output(path) as handle:
            handle.write(obj.model_dump_json(indent=2, exclude_none=True))
            handle.write("\n")
    except OSError as err:
        raise StageError(f"cannot write: {err.strerror}", path) from None
