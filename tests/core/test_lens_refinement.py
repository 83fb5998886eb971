"""reconstruct --refine --distortion: radial terms estimated with the rigid model."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import Phase, assume, example, given, settings
from hypothesis import strategies as st

from tests.lens_scenes import LensScene, lens_scene
from vplan_cli.core.lens import DistortionTerms, Lens, distort_path
from vplan_cli.core.lens_refinement import refine_with_distortion, with_rotations
from vplan_cli.core.planning import plan_reconstruction, sigmas_for
from vplan_cli.core.reconstruction import Center, ProjectiveReconstruction, reconstruct
from vplan_cli.core.refinement import RefinementReport, usable_images
from vplan_cli.errors import DegenerateGeometryError, InputError


def _estimate(
    scene: LensScene, terms: int = 2
) -> tuple[ProjectiveReconstruction, RefinementReport, Lens]:
    images = scene.image_dicts()
    rec = reconstruct(images, Center.centroid)
    return refine_with_distortion(rec.ids, usable_images(images, rec.ids), rec, terms)


@settings(max_examples=4, deadline=None, phases=[Phase.explicit, Phase.generate])
@given(seed=st.integers(0, 2**32 - 1), k1=st.floats(-0.4, -0.05), k2=st.floats(-0.03, 0.03))
# the distorted points hide the second rotation, which the guessed lenses' starts show
@example(seed=83, k1=-0.3711872551668906, k2=-0.0028648780628601246)
@example(seed=3561900122, k1=-0.32107463561284244, k2=0.013669871911678462)
def test_noise_free_terms_and_plan_are_exact(seed: int, k1: float, k2: float) -> None:
    """The lens, its K and the plan are recovered exactly, although no D is given."""
    scene = lens_scene(np.random.default_rng(seed), np.array([k1, k2, 0.0, 0.0, 0.0]))
    images = scene.image_dicts()
    try:  # the linear start on distorted points may refuse (bench_lens.py counts how often)
        rec = reconstruct(images, Center.centroid)
        with_rotations(rec, usable_images(images, rec.ids)).rotations["rotated"]
    except (DegenerateGeometryError, KeyError):
        assume(False)
    rec, report, lens = _estimate(scene)
    assert report.distortion is not None
    np.testing.assert_allclose(report.distortion, [k1, k2], atol=1e-7)
    np.testing.assert_allclose(lens.K, scene.K, rtol=0, atol=1e-6)
    sigmas = sigmas_for(9)
    planned = distort_path(lens, plan_reconstruction(rec, sigmas)[..., :2])
    assert np.abs(planned - scene.rigid_path(sigmas)).max() < 1e-6
    np.testing.assert_allclose(planned[0], scene.images["initial"], atol=1e-8, rtol=0)


def test_noisy_terms_lie_within_their_standard_deviations() -> None:
    inside, total = 0, 0
    for seed in range(4):
        D = np.array([-0.25, 0.01, 0.0, 0.0, 0.0])
        scene = lens_scene(np.random.default_rng([seed, 7]), D, noise_px=0.5)
        _, report, _ = _estimate(scene)
        assert report.distortion is not None
        assert report.distortion_std is not None
        assert np.all(report.distortion_std > 0)
        z = np.abs(report.distortion - D[:2]) / report.distortion_std
        inside += int(np.sum(z < 3))
        total += 2
    assert inside >= total - 1  # 3 sigma: at most one of 8 outside by chance


def test_features_in_the_middle_of_the_image_are_refused() -> None:
    """Far away, the features span < 0.1 of the normalised radius: k1 looks like focal length."""
    D = np.array([-0.3, 0.0, 0.0, 0.0, 0.0])
    scene = lens_scene(np.random.default_rng(3), D, noise_px=0.0, distance=12.0, min_span=0.0)
    with pytest.raises(DegenerateGeometryError, match="span too little of the image"):
        _estimate(scene)


def test_a_scene_without_rotation_images_is_refused() -> None:
    scene = lens_scene(np.random.default_rng(1), np.array([-0.2, 0.0, 0.0, 0.0, 0.0]))
    images = {r: p for r, p in scene.image_dicts().items() if not r.startswith("rotated")}
    rec = reconstruct(images, Center.centroid)
    with pytest.raises(InputError, match="needs a learning rotation"):
        refine_with_distortion(rec.ids, usable_images(images, rec.ids), rec, 1)


def test_linear_refusal_of_distorted_points_is_retried_through_a_guessed_lens() -> None:
    """This scene's distorted points make the linear step refuse (depths of mixed sign).

    The refinement then starts from points undistorted by a guessed lens.
    """
    from vplan_cli.io.features import Features, ImageFeatures, Images
    from vplan_cli.pipeline import plan
    from vplan_cli.pipeline import reconstruct as reconstruct_stage

    k2 = float(np.random.default_rng([3, 98]).uniform(-0.03, 0.03))
    D = np.array([-0.3, k2, 0.0, 0.0, 0.0])
    scene = lens_scene(np.random.default_rng([3, 99]), D)
    with pytest.raises(DegenerateGeometryError, match="mixed sign"):
        reconstruct(scene.image_dicts(), Center.centroid)
    features = Features(
        images=Images(
            **{r: ImageFeatures.from_arrays(scene.ids, uv) for r, uv in scene.images.items()}
        )
    )
    params = reconstruct_stage(
        features, Center.centroid, refine=True, distortion=DistortionTerms.k1k2
    )
    assert params.refinement is not None
    assert params.refinement.distortion is not None
    np.testing.assert_allclose(params.refinement.distortion, D[:2], atol=1e-7)
    traj = plan(params, 9)
    assert np.abs(traj.uv - scene.rigid_path(sigmas_for(9))).max() < 1e-6


def test_six_features_and_one_rotation_give_the_right_plan_or_a_refusal() -> None:
    """Few features, strong distortion, one rotation: a local minimum is refused.

    The local minimum (k2 = -3.7 ± 3.3 on this scene) must be refused, never planned.
    """
    from vplan_cli.io.features import Features, ImageFeatures, Images
    from vplan_cli.pipeline import plan
    from vplan_cli.pipeline import reconstruct as reconstruct_stage

    k2 = float(np.random.default_rng([5, 78]).uniform(-0.03, 0.03))
    scene = lens_scene(np.random.default_rng([5, 77]), np.array([-0.3, k2, 0, 0, 0]), n_features=6)
    images = {r: uv for r, uv in scene.images.items() if r != "rotated2"}
    features = Features(
        images=Images(**{r: ImageFeatures.from_arrays(scene.ids, uv) for r, uv in images.items()})
    )
    refusal: DegenerateGeometryError | None = None
    try:
        params = reconstruct_stage(
            features, Center.centroid, refine=True, distortion=DistortionTerms.k1k2
        )
    except DegenerateGeometryError as err:
        refusal = err
    if refusal is not None:
        assert "do not determine the lens" in refusal.message
        return
    traj = plan(params, 9)
    assert np.abs(traj.uv - scene.rigid_path(sigmas_for(9))).max() < 1e-6
