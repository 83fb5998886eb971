"""Plans that keep every feature in view (issue 12): in view, rigid, exact at the ends.

Rigidity is checked as in test_planning_properties.py: at every waypoint a pose is fitted
with the TRUE K and model (tests/scenes.py, independent of the planner). The brute force
of tests/inview_scenes.py (true poses, a grid of centres, three timings) says when a plan
must exist.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tests.inview_scenes import (
    InViewScene,
    brute_force_in_view,
    tight_view,
    true_plan_images,
)
from tests.scenes import TrueScene, fit_pose, fixed_scene, true_scenes
from vplan_cli.core.planning import plan_arrays, plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import Center, ProjectiveReconstruction, reconstruct
from vplan_cli.core.refinement import refine_reconstruction, usable_images
from vplan_cli.core.visibility import (
    ROTATE_FIRST,
    SYNCHRONOUS,
    TIMINGS,
    TRANSLATE_FIRST,
    ImageRectangle,
    KeptInViewPlan,
    Timing,
    ViaPose,
    _affine_plan,
    _planned,
    _Problem,
    _problem,
    plan_reconstruction_in_view,
    visibility_of,
)
from vplan_cli.errors import InputError, StageError

RIGID_TOL_PX = 1e-6
POINTS = 10
SETTINGS = settings(
    max_examples=8,
    deadline=None,
    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
)


def _plan(
    rec: ProjectiveReconstruction, rect: ImageRectangle, points: int = POINTS
) -> KeptInViewPlan:
    return plan_reconstruction_in_view(rec, sigmas_for(points), rect)


def _cropped(
    scene: TrueScene, pad: float, center: Center = Center.centroid, margin: float = 0.0
) -> tuple[InViewScene, ImageRectangle, ProjectiveReconstruction]:
    """The scene through a camera cropped to its ends plus ``pad`` px, and its reconstruction."""
    view = tight_view(scene, pad)
    rect = ImageRectangle(view.width, view.height, margin)
    return view, rect, reconstruct(view.scene.image_dicts(), center)


def _fixed_problem(
    sigmas: np.ndarray, rotations: bool = True
) -> tuple[TrueScene, ProjectiveReconstruction, _Problem]:
    """The fixed scene about the origin centre, and its plan problem (learning rotations or none)."""
    scene = fixed_scene()
    rec = reconstruct(scene.image_dicts(), Center.origin)
    prob = _problem(plan_arrays(rec), sigmas, rec.pixel_rotations() if rotations else {})
    return scene, rec, prob


def _assert_in_view(planned: np.ndarray, rect: ImageRectangle) -> None:
    u0, u1, v0, v1 = rect.bounds
    uv, depth = planned[..., :2], planned[..., 2]
    assert np.all(depth > 0)
    assert np.all((uv[..., 0] >= u0) & (uv[..., 0] <= u1)), "a feature leaves the image in u"
    assert np.all((uv[..., 1] >= v0) & (uv[..., 1] <= v1)), "a feature leaves the image in v"


def _assert_rigid_and_exact(scene: TrueScene, planned: np.ndarray) -> None:
    for s, uv in enumerate(planned[..., :2]):
        fit = fit_pose(scene.K, scene.model, uv)
        assert fit.rms_px <= RIGID_TOL_PX, f"step {s}: not a rigid motion ({fit.rms_px:.3g} px)"
    np.testing.assert_allclose(planned[0, :, :2], scene.images["initial"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(planned[-1, :, :2], scene.images["desired"], atol=1e-9, rtol=0)


# --------------------------------------------------------------------------- random scenes


@SETTINGS
@given(scene=true_scenes(), pad=st.floats(2.0, 60.0))
def test_kept_in_view_plans_are_in_view_rigid_and_exact(scene: TrueScene, pad: float) -> None:
    """A camera cropped to the ends: every plan returned is in view, rigid and exact.

    The default plan often leaves; every plan returned is in view, rigid and exact at the
    ends; a plan is found whenever the brute force finds one.
    """
    view, rect, rec = _cropped(scene, pad)
    sigmas = sigmas_for(POINTS)
    default = plan_reconstruction(rec, sigmas)
    assume(not _inside(default, rect))
    refusal: StageError | None = None
    try:
        result = _plan(rec, rect)
    except StageError as err:
        refusal = err
    if refusal is not None:
        assert "outside" in str(refusal) or "behind" in str(refusal)
        assert not brute_force_in_view(view, sigmas, margin=0.5), str(refusal)
        return
    assert result.searched
    _assert_in_view(result.planned, rect)
    _assert_rigid_and_exact(view.scene, result.planned)
    assert result.visibility.worst_margin_px >= 0


def _inside(planned: np.ndarray, rect: ImageRectangle) -> bool:
    vis = visibility_of(planned, rect)
    return not vis.behind_camera and vis.worst_margin_px >= rect.margin_px


@SETTINGS
@given(scene=true_scenes(), pad=st.floats(5.0, 40.0), margin=st.floats(0.0, 4.0))
def test_the_margin_is_kept(scene: TrueScene, pad: float, margin: float) -> None:
    _, rect, rec = _cropped(scene, pad, margin=margin)
    try:
        result = _plan(rec, rect)
    except StageError:
        return
    _assert_in_view(result.planned, rect)
    assert result.visibility.worst_margin_px >= margin


@pytest.mark.parametrize("timing", TIMINGS, ids=lambda t: t.name)
def test_every_timing_and_centre_is_rigid(timing: Timing) -> None:
    """Any centre and any pair of profiles is a rigid motion at every waypoint (eq. 14, 17)."""
    scene, rec, prob = _fixed_problem(sigmas_for(8))
    A, B = _affine_plan(prob, timing, None)
    rng = np.random.default_rng(3)
    for centre in (rec.g0, rec.g0 * 0.7 + rng.normal(scale=50, size=3)):
        _assert_rigid_and_exact(scene, _planned(prob, A, B, centre))


@pytest.mark.parametrize(
    "via", [ViaPose((0.5, 0.5, 0.0)), ViaPose((0.0, 0.0, -1.0)), ViaPose((0.5, -0.5, 0.0), 0.3)]
)
def test_via_poses_are_rigid(via: ViaPose) -> None:
    """Products of powers of G01, G0r, G0r2 are conjugates of rotations: both legs are rigid."""
    scene, rec, prob = _fixed_problem(sigmas_for(8))
    for timing in (SYNCHRONOUS, ROTATE_FIRST):
        A, B = _affine_plan(prob, timing, via)
        _assert_rigid_and_exact(scene, _planned(prob, A, B, rec.g0))


def test_the_timings_match_the_true_motion() -> None:
    """Rotate-first about a centre is the true rigid motion that turns about it, then moves."""
    sigmas = sigmas_for(6)
    scene, _, prob = _fixed_problem(sigmas, rotations=False)
    local = np.array([[0.05, -0.2, 0.1]])
    X = scene.cT0[:3, :3] @ local[0] + scene.cT0[:3, 3]
    z_scale = np.mean((scene.model @ scene.cT0[:3, :3].T + scene.cT0[:3, 3])[:, 2])
    centre = scene.K @ X / z_scale  # the same point in the reconstruction's scaled pixels
    for timing in (ROTATE_FIRST, TRANSLATE_FIRST, SYNCHRONOUS):
        A, B = _affine_plan(prob, timing, None)
        planned = _planned(prob, A, B, centre)
        truth, _ = true_plan_images(scene, local, (timing.rotation, timing.translation), sigmas)
        np.testing.assert_allclose(planned[..., :2], truth[0], atol=1e-6)


# --------------------------------------------------------------------------- choices


def test_a_default_plan_in_view_is_returned_unchanged() -> None:
    scene = fixed_scene()
    rec = reconstruct(scene.image_dicts(), Center.centroid)
    result = _plan(rec, ImageRectangle(1280, 1024, 10))
    assert not result.searched
    np.testing.assert_array_equal(
        result.planned[1:-1], plan_reconstruction(rec, sigmas_for(POINTS))[1:-1]
    )
    assert result.choice.timing == SYNCHRONOUS


def test_no_plan_names_the_feature_the_step_and_the_distance() -> None:
    """Ends inside, but a rectangle so tight that nothing fits: how close the best came."""
    view, rect, rec = _cropped(fixed_scene(desired_rotvec=(0.5, -1.5, 0.3)), 1.0)
    assert not _inside(plan_reconstruction(rec, sigmas_for(POINTS)), rect)
    with pytest.raises(StageError, match=r"feature id \d+ [0-9.]+ px outside at step \d+"):
        _plan(rec, rect)
    assert not brute_force_in_view(view, sigmas_for(POINTS))


def test_ends_outside_the_rectangle_are_refused() -> None:
    scene = fixed_scene()
    rec = reconstruct(scene.image_dicts(), Center.centroid)
    with pytest.raises(StageError, match=r"feature id \d+ is .* px outside .* observed"):
        _plan(rec, ImageRectangle(1280, 1024, 470))


@pytest.mark.parametrize(("w", "h", "m"), [(0, 10, 0.0), (10, 10, 5.0), (100, 100, -1.0)])
def test_bad_rectangles_are_input_errors(w: int, h: int, m: float) -> None:
    with pytest.raises(InputError):
        ImageRectangle(w, h, m)


def test_profiles_are_monotone_and_exact_at_the_ends() -> None:
    sigmas = sigmas_for(13)
    for timing in TIMINGS:
        alpha, beta = timing.profiles(sigmas)
        for p in (alpha, beta):
            assert p[0] == 0.0
            assert p[-1] == 1.0
            assert np.all(np.diff(p) >= 0)


# --------------------------------------------------------------------------- noise


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_refined_inputs_give_in_view_plans_that_end_on_the_observations(seed: int) -> None:
    """With noisy images and --refine, the plan is in view and ends on the observed images.

    It is as near a rigid motion (true K and model) as the default plan of the same
    reconstruction (measured: 0.43-0.51 px for both at 0.3 px noise).
    """
    base = fixed_scene(desired_rotvec=(0.0, 0.0, 2.5))
    rng = np.random.default_rng(seed)
    images = {r: uv + rng.normal(scale=0.3, size=uv.shape) for r, uv in base.images.items()}
    noisy = TrueScene(base.K, base.cT0, base.cT1, base.model, base.motions, images)
    view = tight_view(noisy, 3.0)
    maps = view.scene.image_dicts()
    rec = reconstruct(maps, Center.centroid)
    rec, _ = refine_reconstruction(rec.ids, usable_images(maps, rec.ids), rec)
    rect = ImageRectangle(view.width, view.height)
    default = plan_reconstruction(rec, sigmas_for(POINTS))
    assert not _inside(default, rect)
    result = _plan(rec, rect)
    _assert_in_view(result.planned, rect)
    np.testing.assert_allclose(result.planned[0, :, :2], view.scene.images["initial"], atol=1e-9)
    np.testing.assert_allclose(result.planned[-1, :, :2], view.scene.images["desired"], atol=1e-9)

    def worst_rms(planned: np.ndarray) -> float:
        return max(fit_pose(view.scene.K, base.model, uv).rms_px for uv in planned[..., :2])

    assert worst_rms(result.planned) <= 1.5 * worst_rms(default) + 0.1


def test_brute_force_sanity() -> None:
    """The brute force accepts the true plan of a scene that is comfortably in view."""
    view = InViewScene(fixed_scene())
    assert brute_force_in_view(view, sigmas_for(5))


def test_via_poses_are_searched_when_no_direct_geodesic_fits(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """With the direct timings taken away, the search turns through a via orientation.

    The via orientation is built from the learning rotations; the plan is still in view,
    rigid and exact at the ends.
    """
    import vplan_cli.core.visibility as visibility

    monkeypatch.setattr(visibility, "TIMINGS", ())
    view, rect, rec = _cropped(fixed_scene(desired_rotvec=(0.0, 0.0, 2.5)), 3.0, Center.origin)
    assert not _inside(plan_reconstruction(rec, sigmas_for(POINTS)), rect)
    result = _plan(rec, rect)
    assert result.choice.via is not None
    _assert_in_view(result.planned, rect)
    _assert_rigid_and_exact(view.scene, result.planned)
