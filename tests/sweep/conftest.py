"""Fixtures of the sweep tests: the in-process ``vplan`` runner of the CLI tests."""

from __future__ import annotations

from tests.cli.conftest import vplan

__all__ = ["vplan"]
