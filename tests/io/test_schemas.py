"""The committed schemas/ must match the pydantic models."""

from pathlib import Path

import pytest

from vplan_cli.io.schemas import file_models, schema_text

SCHEMAS = Path(__file__).resolve().parents[2] / "schemas"


@pytest.mark.parametrize("name", sorted(file_models()))
def test_committed_schema_matches_model(name: str) -> None:
    path = SCHEMAS / f"{name}.schema.json"
    assert path.exists(), f"{path} missing: run `make schemas`"
    assert path.read_text(encoding="utf-8") == schema_text(file_models()[name]), (
        f"{path} drifted from the model: run `make schemas` and commit"
    )


def test_no_stale_schema_files() -> None:
    names = {p.name.removesuffix(".schema.json") for p in SCHEMAS.glob("*.schema.json")}
    assert names == set(file_models()), "schemas/ holds files for models that no longer exist"
