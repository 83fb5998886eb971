"""JSON Schemas of every file kind, generated from the pydantic models.

``python -m vplan_cli.io.schemas DIR`` (``make schemas``) writes ``DIR/<name>.schema.json``;
``tests/io/test_schemas.py`` fails when the committed files drift from the models.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pydantic import BaseModel

from vplan_cli.io.capture import Capture
from vplan_cli.io.features import Features
from vplan_cli.io.inview import PlanRecord
from vplan_cli.io.params import Params
from vplan_cli.io.scene import Scene
from vplan_cli.io.summary import Summary
from vplan_cli.io.trajectory import TrajectoryRow


def file_models() -> dict[str, type[BaseModel]]:
    """Every file kind with a schema, by schema name. Add new file kinds here."""
    from vplan_cli.sweep.report import SweepSummary
    from vplan_cli.sweep.spec import SweepSpec
    from vplan_cli.sweep.store import SweepManifest, SweepRow

    return {
        "scene": Scene,
        "features": Features,
        "params": Params,
        "trajectory-row": TrajectoryRow,
        "capture": Capture,
        "summary": Summary,
        "plan": PlanRecord,
        "sweep-spec": SweepSpec,
        "sweep-row": SweepRow,
        "sweep-summary": SweepSummary,
        "sweep-manifest": SweepManifest,
    }


def schema_text(model: type[BaseModel]) -> str:
    """The schema of a model, as committed (sorted keys, 2-space indent, final newline)."""
    return json.dumps(model.model_json_schema(mode="validation"), indent=2, sort_keys=True) + "\n"


def write_schemas(directory: Path) -> list[Path]:
    """Write every schema into ``directory``; returns the paths written."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, model in file_models().items():
        path = directory / f"{name}.schema.json"
        path.write_text(schema_text(model), encoding="utf-8")
        written.append(path)
    return written


if __name__ == "__main__":
    for path in write_schemas(Path(sys.argv[1] if len(sys.argv) > 1 else "schemas")):
        print(f"wrote {path}")
