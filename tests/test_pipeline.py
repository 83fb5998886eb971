"""The stages as a Python API (``vplan_cli.pipeline``): file models in, file models out.

Checked against ground truth: the simulated features are the projections of the scene, the
plan ends on the observed images and is the projection of a rigid motion, the servo reaches
the desired pose; extraction of rendered images finds the simulated features. Nothing prints.
"""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.scenes import TrueScene, fit_pose, true_scenes
from vplan_cli import pipeline
from vplan_cli.core.geometry import project
from vplan_cli.core.jacobian import DepthSource
from vplan_cli.core.reconstruction import Center
from vplan_cli.core.servo import ServoSettings
from vplan_cli.core.simulation import features_in_camera
from vplan_cli.errors import InputError, VplanError, VplanWarning
from vplan_cli.io.files import read_model
from vplan_cli.io.scene import Scene

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "data" / "scenes" / "paper.json"
WORKCELL = REPO / "data" / "scenes" / "workcell.json"


@pytest.fixture(scope="module")
def scene() -> Scene:
    return read_model(PAPER, Scene)


def _small_workcell() -> Scene:
    """The workcell scene at half resolution (640x512, same view)."""
    raw: dict[str, Any] = json.loads(WORKCELL.read_text())
    K = raw["camera"]["K"]
    raw["camera"]["K"] = [[K[0][0] / 2, 0, K[0][2] / 2], [0, K[1][1] / 2, K[1][2] / 2], [0, 0, 1]]
    raw["camera"]["width"], raw["camera"]["height"] = 640, 512
    return Scene.model_validate(raw)


def test_simulate_gives_the_exact_projections(scene: Scene) -> None:
    sim = pipeline.simulate(scene)
    assert sim.rendered is None  # no markers in the paper scene
    poses = pipeline.learning_poses_of(scene)
    K = np.asarray(scene.camera.K)
    for role, img in sim.features.roles().items():
        uv, _ = project(
            K, features_in_camera(scene.camera.pose.matrix(), poses[role], scene.model_points())
        )
        got = np.array([[p.u, p.v] for p in img.points])
        assert [p.id for p in img.points] == scene.feature_ids().tolist()
        np.testing.assert_allclose(got, uv, atol=1e-9)


def test_simulate_noise_is_seeded_and_bad_noise_is_refused(scene: Scene) -> None:
    a, b = pipeline.simulate(scene, 0.5, 7), pipeline.simulate(scene, 0.5, 7)
    c, exact = pipeline.simulate(scene, 0.5, 8), pipeline.simulate(scene)
    assert a.features == b.features
    assert a.features != c.features
    d = np.array(
        [
            [p.u - q.u, p.v - q.v]
            for p, q in zip(
                a.features.images.initial.points, exact.features.images.initial.points, strict=True
            )
        ]
    )
    assert 0 < np.abs(d).max() < 5 * 0.5
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(InputError, match="noise"):
            pipeline.simulate(scene, bad)


@pytest.mark.parametrize("center", ["centroid", "paper", "origin"])
def test_reconstruct_and_plan_follow_a_rigid_motion(scene: Scene, center: Any) -> None:
    features = pipeline.simulate(scene).features
    params = pipeline.reconstruct(features, center)
    assert params.center == center
    assert not params.refined
    traj = pipeline.plan(params, 8)
    assert traj.uv.shape == (10, 8, 2)
    assert traj.depths is not None
    np.testing.assert_allclose(traj.sigmas, np.arange(10) / 9)
    np.testing.assert_allclose(traj.uv[0], np.asarray(params.initial_points), atol=1e-9)
    np.testing.assert_allclose(traj.uv[-1], np.asarray(params.desired_points), atol=1e-9)
    K, model = np.asarray(scene.camera.K), scene.model_points()
    for uv in traj.uv:  # every waypoint: the true camera seeing a rigid motion of the model
        assert fit_pose(K, model, uv).rms_px < 1e-6


def test_reconstruct_refined_records_its_report(scene: Scene) -> None:
    features = pipeline.simulate(scene, 0.3, 1).features
    linear, refined = pipeline.reconstruct(features), pipeline.reconstruct(features, refine=True)
    assert refined.refined
    assert refined.refinement is not None
    assert linear.refinement is None
    assert refined.refinement.final_rms_px <= refined.refinement.initial_rms_px


def test_reconstruct_takes_the_centre_by_name(scene: Scene) -> None:
    """A centre given as its string (as in the README example) works for both methods."""
    features = pipeline.simulate(scene, 0.3, 1).features
    for refine in (False, True):
        params = pipeline.reconstruct(features, "centroid", refine=refine)  # type: ignore[arg-type]  # the name, not the enum, on purpose
        assert params.center == Center.centroid


def test_reconstruct_names_the_missing_image(scene: Scene) -> None:
    features = pipeline.simulate(scene).features
    features = features.model_copy(
        update={"images": features.images.model_copy(update={"rotated": None})}
    )
    with pytest.raises(InputError, match=r"images\.rotated: missing"):
        pipeline.reconstruct(features, Center.paper)


def test_servo_reaches_the_desired_pose(scene: Scene) -> None:
    traj = pipeline.plan(pipeline.reconstruct(pipeline.simulate(scene).features), 10)
    result = pipeline.servo(traj, scene, log="run.mcap", scene_source=PAPER)
    s = result.summary
    assert result.run.converged
    assert s.converged
    assert s.final_feature_error_px < 0.01
    assert s.final_position_error_m < 1e-4
    assert (s.log, s.scene, s.trajectory) == ("run.mcap", str(PAPER), "trajectory")
    assert s.controller.jacobian == "true"
    assert s.estimate is None
    record = result.record()
    assert record.q.shape == result.run.q.shape
    assert record.references.shape == (12, 16)
    np.testing.assert_allclose(record.dq[:-1] * result.step, np.diff(result.run.q, axis=0))


def test_servo_with_an_estimated_jacobian(scene: Scene) -> None:
    traj = pipeline.plan(pipeline.reconstruct(pipeline.simulate(scene).features), 10)
    errors = pipeline.EstimateErrors(intrinsics_error=0.05, depth=DepthSource.planned)
    result = pipeline.servo(traj, scene, ServoSettings(max_iterations=3000), errors)
    assert result.summary.controller.jacobian == "estimated"
    assert result.summary.estimate is not None
    assert result.summary.estimate.depth == "planned"
    scale = result.summary.estimate.depth_scale_m
    assert scale is not None
    assert scale > 0
    assert result.run.converged


def test_servo_refuses_what_does_not_belong_together(scene: Scene) -> None:
    traj = pipeline.plan(pipeline.reconstruct(pipeline.simulate(scene).features), 2)
    no_robot = scene.model_copy(update={"robot": None})
    with pytest.raises(InputError, match="has no robot") as err:
        pipeline.servo(traj, no_robot, scene_source="s.json")
    assert err.value.source == "s.json"
    other = type(traj)(sigmas=traj.sigmas, ids=traj.ids, uv=traj.uv + 50.0, depths=traj.depths)
    with pytest.raises(InputError, match="step 0 is") as err:
        pipeline.servo(other, scene, trajectory_source="t.csv")
    assert err.value.source == "t.csv"
    with pytest.raises(InputError, match="gain") as err:
        pipeline.servo(traj, scene, ServoSettings(gain=-1.0))
    assert err.value.setting == "gain"
    for bad, field in (
        (pipeline.EstimateErrors(intrinsics_error=1.5), "intrinsics_error"),
        (pipeline.EstimateErrors(depth_error=-1.0), "depth_error"),
        (
            pipeline.EstimateErrors(camera_rotation_error_deg=float("nan")),
            "camera_rotation_error_deg",
        ),
    ):
        with pytest.raises(InputError) as err:
            pipeline.servo(traj, scene, estimate=bad)
        assert err.value.setting == field


def test_servo_warnings_go_to_the_callback_or_python_warnings(scene: Scene) -> None:
    traj = pipeline.plan(pipeline.reconstruct(pipeline.simulate(scene).features), 2)
    shifted = traj.uv.copy()
    shifted[-1] += 10.0  # the last step is no longer the desired image
    traj = type(traj)(sigmas=traj.sigmas, ids=traj.ids, uv=shifted, depths=traj.depths)
    seen: list[str] = []
    setup = pipeline.servo_setup(traj, scene, warn=seen.append)
    assert len(seen) == 1
    assert "the last step is" in seen[0]
    assert setup.desired_offset_px > 5
    with pytest.warns(VplanWarning, match="the last step is"):
        pipeline.servo_setup(traj, scene)


def test_render_then_extract_finds_the_simulated_features(
    capsys: pytest.CaptureFixture[str],
) -> None:
    scene = _small_workcell()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the workcell's tags are all in view
        sim = pipeline.simulate(scene, seed=3)
    rendered = sim.rendered
    assert rendered is not None
    assert rendered.warnings == ()
    assert list(rendered.images) == ["initial", "translated", "rotated", "desired", "rotated2"]
    assert all(
        img.shape == (512, 640) and img.dtype == np.uint8 for img in rendered.images.values()
    )
    assert len(rendered.joints) == 5
    capture = rendered.capture("scene.json")
    assert capture.source.kind == "simulation"
    assert capture.source.bag is None
    assert set(rendered.png_files()) == {e.file for e in capture.roles().values()}
    found = pipeline.extract(capture, rendered.images)
    assert found.dropped == ()
    assert found.ids.tolist() == scene.feature_ids().tolist()
    for role, img in sim.features.roles().items():
        exact = np.array([[p.u, p.v] for p in img.points])
        got = np.array([[p.u, p.v] for p in found.features.roles()[role].points])
        assert np.abs(got - exact).max() < 0.5, role
    # a tag missing from one image: refused, or dropped everywhere with a warning
    images = dict(rendered.images)
    images["desired"] = np.full_like(images["desired"], 128)
    with pytest.raises(InputError, match="no AprilTag"):
        pipeline.extract(capture, images)
    out = capsys.readouterr()
    assert out.out == ""
    assert out.err == ""


def test_extract_drops_missing_tags_only_when_allowed() -> None:
    scene = _small_workcell()
    rendered = pipeline.render_learning(scene, seed=1)
    capture = rendered.capture(None)
    images = dict(rendered.images)
    ids = scene.feature_ids()
    # paint over the first tag in the desired image: its centre is the simulated feature
    sim = pipeline.simulate(scene, render=False).features
    uv = np.array([[p.u, p.v] for p in sim.images.desired.points])
    half = int(0.45 * np.linalg.norm(uv[1:] - uv[0], axis=1).min())  # clear of the others
    u, v = np.round(uv[0]).astype(int)
    img = images["desired"].copy()
    img[max(v - half, 0) : v + half, max(u - half, 0) : u + half] = 128
    images["desired"] = img
    with pytest.raises(InputError, match=f"lacks ids \\[{ids[0]}\\]"):
        pipeline.extract(capture, images)
    seen: list[str] = []
    found = pipeline.extract(capture, images, allow_missing=True, warn=seen.append)
    assert found.dropped == (int(ids[0]),)
    assert found.ids.tolist() == ids[1:].tolist()
    assert len(seen) == 1
    assert "dropped tags" in seen[0]


def test_every_stage_error_is_a_vplan_error(scene: Scene) -> None:
    bad = scene.model_copy(update={"markers": None})
    with pytest.raises(VplanError, match="no markers"):
        pipeline.render_learning(bad)


def test_the_light_stages_import_no_heavy_module() -> None:
    code = (
        "import sys\n"
        "from vplan_cli import pipeline\n"
        "from vplan_cli.io.files import read_model\n"
        "from vplan_cli.io.scene import Scene\n"
        f"scene = read_model(__import__('pathlib').Path({str(PAPER)!r}), Scene)\n"
        "pipeline.plan(pipeline.reconstruct(pipeline.simulate(scene).features), 3)\n"
        "heavy = [m for m in ('roboticstoolbox', 'cv2', 'matplotlib', 'rosbags', 'spatialmath')"
        " if m in sys.modules]\n"
        "print('HEAVY=' + ','.join(heavy))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip().splitlines()[-1] == "HEAVY="


def _scene_of(truth: TrueScene) -> Scene:
    """A scene file model of a random true scene (camera frame = base frame)."""

    def pose(T: np.ndarray) -> dict[str, Any]:
        return {"translation": T[:3, 3].tolist(), "rotation": T[:3, :3].tolist()}

    def axis_angle(rotvec: np.ndarray) -> dict[str, Any]:
        angle = float(np.linalg.norm(rotvec))
        return {"axis": (rotvec / angle).tolist(), "angle_deg": float(np.degrees(angle))}

    m = truth.motions
    return Scene.model_validate(
        {
            "name": "random",
            "camera": {"K": truth.K.tolist(), "pose": pose(np.eye(4))},
            "features": [
                {"id": int(i), "position": p.tolist()}
                for i, p in zip(truth.ids, truth.model, strict=True)
            ],
            "initial_pose": pose(truth.cT0),
            "desired_pose": pose(truth.cT1),
            "learning": {
                "translation": m.translation.tolist(),
                "rotation": axis_angle(m.rotation),
                "rotation2": None if m.rotation2 is None else axis_angle(m.rotation2),
            },
        }
    )


@settings(max_examples=10, deadline=None, suppress_health_check=list(HealthCheck))
@given(truth=true_scenes(max_desired_deg=120.0), center=st.sampled_from(list(Center)))
def test_random_scenes_through_the_api_plan_rigid_motions(truth: TrueScene, center: Center) -> None:
    scene = _scene_of(truth)
    features = pipeline.simulate(scene).features
    np.testing.assert_allclose(
        [[p.u, p.v] for p in features.images.initial.points], truth.images["initial"], atol=1e-9
    )
    traj = pipeline.plan(pipeline.reconstruct(features, center), 5)
    np.testing.assert_allclose(traj.uv[0], truth.images["initial"], atol=1e-9)
    np.testing.assert_allclose(traj.uv[-1], truth.images["desired"], atol=1e-9)
    for uv in traj.uv:
        assert fit_pose(truth.K, truth.model, uv).rms_px < 1e-6


def test_the_pipeline_knows_nothing_of_typer_and_prints_nothing() -> None:
    import ast

    for path in sorted((REPO / "vplan_cli" / "pipeline").glob("*.py")):
        tree = ast.parse(path.read_text())
        imported = {
            alias.name.split(".")[0]
            for node in ast.walk(tree)
            if isinstance(node, ast.Import | ast.ImportFrom)
            for alias in (
                node.names if isinstance(node, ast.Import) else [ast.alias(node.module or "")]
            )
        }
        assert not imported & {"typer", "rich", "click"}, path.name
        assert "vplan_cli.cli" not in path.read_text(), path.name
        calls = [
            n.func.id
            for n in ast.walk(tree)
            if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)
        ]
        assert "print" not in calls, path.name
