"""The capture file model, its atomic writer and its image loader."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from vplan_cli.errors import InputError
from vplan_cli.io.capture import (
    Capture,
    CapturedImage,
    CaptureSource,
    capture_of,
    encode_png,
    load_image,
    read_capture,
    write_capture,
)

SOURCE = CaptureSource(kind="bag", bag="cam.bag", topic="/camera/image_raw", storage="ros1")


def _entry(role: str, w: int = 8, h: int = 6) -> CapturedImage:
    return CapturedImage(file=f"{role}.png", width=w, height=h, encoding="mono8", index=1)


def _capture(roles: tuple[str, ...] = ("initial", "translated", "desired")) -> Capture:
    return capture_of({r: _entry(r) for r in roles}, SOURCE)


def test_capture_round_trips_through_its_writer(tmp_path: Path) -> None:
    images = {
        r: np.full((6, 8), i * 40, np.uint8)
        for i, r in enumerate(("initial", "translated", "rotated", "desired"))
    }
    cap = capture_of({r: _entry(r) for r in images}, SOURCE)
    path = write_capture(
        tmp_path / "out", cap, {f"{r}.png": encode_png(img) for r, img in images.items()}
    )
    assert path == tmp_path / "out" / "capture.json"
    back = read_capture(path)
    assert back == cap
    assert list(back.roles()) == ["initial", "translated", "rotated", "desired"]
    for role, entry in back.roles().items():
        assert np.array_equal(load_image(path, role, entry), images[role])
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "capture.json",
        "desired.png",
        "initial.png",
        "rotated.png",
        "translated.png",
    ]


def test_required_roles_are_enforced() -> None:
    with pytest.raises(InputError, match="need frames for translated, desired"):
        capture_of({"initial": _entry("initial")}, SOURCE)


@pytest.mark.parametrize("name", ["/etc/passwd", "../up.png", ""])
def test_image_files_must_stay_inside_the_capture_directory(tmp_path: Path, name: str) -> None:
    raw = json.loads(_capture().model_dump_json())
    raw["images"]["initial"]["file"] = name
    path = tmp_path / "capture.json"
    path.write_text(json.dumps(raw))
    with pytest.raises(InputError, match=r"images.initial.file: .*inside the capture's directory"):
        read_capture(path)


def test_missing_wrong_size_and_undecodable_images_name_the_role(tmp_path: Path) -> None:
    path = write_capture(
        tmp_path,
        _capture(),
        {
            "initial.png": encode_png(np.zeros((6, 8), np.uint8)),
            "translated.png": encode_png(np.zeros((7, 8), np.uint8)),
            "desired.png": b"not a png",
        },
    )
    cap = read_capture(path)
    assert load_image(path, "initial", cap.images.initial).shape == (6, 8)
    with pytest.raises(
        InputError, match=r"images.translated: translated.png is 8x7, the capture says 8x6"
    ):
        load_image(path, "translated", cap.images.translated)
    with pytest.raises(InputError, match=r"images.desired: cannot decode image file desired.png"):
        load_image(path, "desired", cap.images.desired)
    (tmp_path / "initial.png").unlink()
    with pytest.raises(
        InputError, match=r"images.initial: image file initial.png not found"
    ) as err:
        load_image(path, "initial", cap.images.initial)
    assert err.value.source == str(path)


def test_a_failed_write_leaves_no_image_behind(tmp_path: Path) -> None:
    (tmp_path / "capture.json").mkdir()  # the json cannot be written over a directory
    with pytest.raises(InputError, match="is a directory"):
        write_capture(tmp_path, _capture(), {"initial.png": encode_png(np.zeros((6, 8), np.uint8))})
    assert not (tmp_path / "initial.png").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["capture.json"]


def test_bad_json_is_an_input_error(tmp_path: Path) -> None:
    path = tmp_path / "capture.json"
    path.write_text('{"images": {}}')
    with pytest.raises(InputError, match=r"images.initial: Field required"):
        read_capture(path)


def test_capture_writer_keeps_an_earlier_capture_until_it_commits(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import os

    from tests.io.test_outputs import snapshot, temporaries
    from vplan_cli.errors import StageError
    from vplan_cli.io.capture import CaptureWriter

    png = encode_png(np.zeros((6, 8), np.uint8))
    with CaptureWriter(tmp_path) as writer:
        for role in ("initial", "translated", "desired"):
            writer.add(f"{role}.png", png)
        writer.commit(_capture())
    before = snapshot(tmp_path)
    real = os.rename
    failed: list[bool] = []

    def failing(src: str, dst: str) -> None:  # the first rename onto capture.json
        if Path(str(dst)).name == "capture.json" and not failed:
            failed.append(True)
            raise PermissionError(13, "Permission denied")
        real(src, dst)

    def capture_again() -> None:
        with CaptureWriter(tmp_path) as writer:
            for role in ("initial", "translated", "desired"):
                writer.add(f"{role}.png", encode_png(np.full((6, 8), 9, np.uint8)))
            writer.commit(_capture())

    monkeypatch.setattr(os, "rename", failing)
    with pytest.raises(StageError, match="Permission denied"):
        capture_again()
    monkeypatch.undo()
    assert snapshot(tmp_path) == before  # the earlier images are whole, none deleted
    assert temporaries(tmp_path) == []
