"""Tags rendered through a real lens are detected where the lens images their centres."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from vplan_cli.core.detection import detect_tags, diagonal_intersection
from vplan_cli.core.geometry import project, transform
from vplan_cli.core.lens import Lens
from vplan_cli.core.rendering import TagModel, render_tags, sensor_image, tag_frame, tag_views

K = np.array([[420.0, 0.0, 320.0], [0.0, 420.0, 240.0], [0.0, 0.0, 1.0]])
CAMERA = transform(Rotation.from_rotvec([math.pi, 0, 0]).as_matrix(), np.array([0.0, 0.0, 0.6]))
LENS = Lens(K, "plumb_bob", np.array([-0.35, 0.05, 0.0, 0.0, 0.0]))


def _tags() -> list[TagModel]:
    """Six 5 cm tags out to a normalised radius of ~0.5, where the lens bends their edges."""
    spots = [(-0.22, -0.12), (0.0, -0.14), (0.22, -0.12), (-0.22, 0.12), (0.0, 0.14), (0.22, 0.12)]
    return [
        TagModel(id=k, eTt=tag_frame(np.array([x, y, 0.0]), [0, 0, 1.0], [0, 1, 0]), size_m=0.05)
        for k, (x, y) in enumerate(spots)
    ]


def test_tag_centres_through_the_lens() -> None:
    tags = _tags()
    views = tag_views(K, CAMERA, np.eye(4), tags)
    image = sensor_image(render_tags(640, 480, views, 120.0, 4, LENS))
    found = detect_tags(image)
    centres = np.array([tag.eTt[:3, 3] for tag in tags])
    ideal, _ = project(K, (centres - CAMERA[:3, 3]) @ CAMERA[:3, :3])  # cTb X
    truth = LENS.distort(ideal)
    assert np.linalg.norm(truth - ideal, axis=1).max() > 5.0  # the lens moves them by pixels
    assert sorted(found.corners) == list(range(6))
    aware = [
        np.linalg.norm(LENS.distort(diagonal_intersection(LENS.undistort(c))[None])[0] - truth[i])
        for i, c in found.corners.items()
    ]
    plain = [np.linalg.norm(diagonal_intersection(c) - truth[i]) for i, c in found.corners.items()]
    # the edge fits still see curved sides (measured: max 0.10 px aware, 0.13 px plain)
    assert max(aware) < 0.15
    assert np.mean(aware) < np.mean(plain)
