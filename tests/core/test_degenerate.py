"""Degenerate geometry is bad input: detected from the numbers, with advice (noise-free and noisy)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from tests.scenes import CUBE, TrueScene, fixed_scene
from vplan_cli.core.reconstruction import Center, reconstruct
from vplan_cli.errors import DegenerateGeometryError, InputError, Remedy

FLAT = np.array([[x, y, 0.05] for x in (0, 0.05, 0.1) for y in (0, 0.05, 0.1)][:8])


def _noisy(
    scene: TrueScene, sigma: float, seed: int = 1
) -> dict[str, dict[int, tuple[float, float]]]:
    rng = np.random.default_rng(seed)
    return {
        role: {i: (u + rng.normal(0, sigma), v + rng.normal(0, sigma)) for i, (u, v) in pts.items()}
        for role, pts in scene.image_dicts().items()
    }


EXACT_CASES = [
    ({"model": CUBE[:5]}, Center.centroid, "5 features, need at least 6"),
    ({"model": FLAT}, Center.centroid, "coplanar"),
    ({"translation": (0.0, 0.0, 0.0)}, Center.centroid, "translated: "),
    ({"rotation": (0.0, 0.0, 0.0)}, Center.paper, "rotated: "),
    ({"rotation": (0.0, 0.0, np.radians(0.4))}, Center.paper, "rotated: "),
    ({"rotation": (0.0, 0.0, 0.0)}, Center.origin, "rotated: "),
    ({"rotation2": (0.0, 0.0, np.radians(20))}, Center.origin, "rotated2: its axis"),
]


@pytest.mark.parametrize(("scene_kwargs", "center", "match"), EXACT_CASES)
def test_degenerate_learning_images_are_refused(
    scene_kwargs: dict[str, Any], center: Center, match: str
) -> None:
    with pytest.raises(DegenerateGeometryError, match=match):
        reconstruct(fixed_scene(**scene_kwargs).image_dicts(), center)


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize(
    ("scene_kwargs", "center", "match"), [EXACT_CASES[i] for i in (0, 2, 3, 5)]
)
def test_degenerate_learning_images_are_refused_under_noise(
    scene_kwargs: dict[str, Any], center: Center, match: str, seed: int
) -> None:
    """0.1 px noise must not hide a missing translation or rotation (residual-based checks).

    Coplanarity, parallel rotation axes and a real but tiny rotation (0.4°, moving the
    features 0.3 px) are told reliably only on (nearly) noise-free input by the linear
    method: measured 17/20, about 10/20 and 9/10 refusals at 0.1 px.
    """
    with pytest.raises(DegenerateGeometryError, match="|".join([match, "depths of mixed sign"])):
        reconstruct(_noisy(fixed_scene(**scene_kwargs), 0.1, seed), center)


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("center", [Center.centroid, Center.paper, Center.origin])
def test_the_same_scene_without_the_defect_reconstructs_under_noise(
    center: Center, seed: int
) -> None:
    """The thresholds above must not refuse a sound scene with 0.1 px noise.

    The linear method itself (not the checks) breaks down beyond: eq. (24) then gives
    depths of mixed sign or a G01 that is not similar to a rotation in about 7 % (0.2 px)
    and 25 % (0.5 px) of seeds (30 seeds each). ``--refine`` starts from this result.
    """
    reconstruct(_noisy(fixed_scene(), 0.1, seed), center)


def test_a_tiny_but_exact_translation_is_enough() -> None:
    rec = reconstruct(fixed_scene(translation=(1e-4, 0.0, 0.0)).image_dicts(), Center.centroid)
    assert rec.fits["desired"].residual_max_px < 1e-6


def test_an_image_that_is_not_a_pure_translation_is_refused() -> None:
    scene = fixed_scene()
    images = scene.image_dicts()
    images["translated"] = images["desired"]
    with pytest.raises(DegenerateGeometryError, match="translated: a pure translation explains"):
        reconstruct(images, Center.centroid)


def test_ids_that_differ_between_images_name_the_image_and_ids() -> None:
    images = fixed_scene().image_dicts()
    del images["desired"][12]
    images["desired"][99] = (1.0, 2.0)
    with pytest.raises(
        InputError, match=r"images.desired: ids \[12\] missing, ids \[99\] not in initial"
    ):
        reconstruct(images, Center.centroid)


@pytest.mark.parametrize(
    ("center", "role"), [(Center.paper, "rotated"), (Center.origin, "rotated2")]
)
def test_a_centre_names_the_image_it_needs(center: Center, role: str) -> None:
    images = fixed_scene().image_dicts()
    del images[role]
    with pytest.raises(
        InputError, match=f"images.{role}: missing; the {center} centre needs it"
    ) as err:
        reconstruct(images, center)
    # the core names no flag: the remedy is structured, the CLI words it as --center
    assert err.value.remedy is Remedy.centroid_center
    assert "--" not in str(err.value)
    assert "center='centroid'" in str(err.value)


def test_centroid_ignores_a_degenerate_rotation_image() -> None:
    images = fixed_scene(rotation=(0.0, 0.0, 0.0)).image_dicts()
    reconstruct(images, Center.centroid)
