"""ROS map_server loading, thresholds and errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from megadagger.tracks import MapError, OccupancyMap


def _write_map(tmp: Path, pixels: np.ndarray, yaml_text: str, image_name: str = "m.png") -> Path:
    Image.fromarray(pixels.astype(np.uint8)).save(tmp / image_name)
    y = tmp / "m.yaml"
    y.write_text(yaml_text)
    return y


GOOD = "image: m.png\nresolution: 0.1\norigin: [1.0, 2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"


def test_image_rows_are_flipped_and_thresholded(tmp_path: Path) -> None:
    px = np.full((4, 5), 255)
    px[0, 0] = 0  # top-left of the image = far row of the map
    px[3, 4] = 128  # bottom-right, exactly 128 -> occupied under f1tenth_gym's rule
    px[2, 2] = 129
    m = OccupancyMap.from_yaml(_write_map(tmp_path, px, GOOD))
    assert m.occupied.shape == (4, 5)
    assert m.occupied[3, 0] and m.occupied[0, 4] and not m.occupied[1, 2]
    assert m.occupied.sum() == 2
    # world placement: cell (0, 4) spans x in [1.4, 1.5), y in [2.0, 2.1)
    assert m.is_occupied(np.array([1.45, 2.05]))
    assert not m.is_occupied(np.array([1.35, 2.05]))


def test_honour_thresholds_and_negate(tmp_path: Path) -> None:
    px = np.array([[0, 100, 200, 255]])
    px = np.vstack([px, px])
    y = _write_map(tmp_path, px, GOOD)
    m = OccupancyMap.from_yaml(y, honour_thresholds=True)
    # p = (255 - v)/255 > 0.65  <=>  v < 89.25
    assert m.occupied[0].tolist() == [True, False, False, False]
    y.write_text(GOOD.replace("negate: 0", "negate: 1"))
    m2 = OccupancyMap.from_yaml(y, honour_thresholds=True)
    assert m2.occupied[0].tolist() == [False, False, True, True]  # p = v/255 > 0.65


def test_edt_in_metres_and_cached(tmp_path: Path) -> None:
    px = np.full((5, 5), 255)
    px[2, 2] = 0
    m = OccupancyMap.from_yaml(_write_map(tmp_path, px, GOOD))
    assert m.edt[2, 2] == 0.0
    assert m.edt[2, 4] == pytest.approx(0.2)
    assert m.edt[0, 0] == pytest.approx(0.1 * np.sqrt(8))
    assert m.edt is m.edt


def test_stale_image_key_falls_back_to_yaml_stem(tmp_path: Path) -> None:
    px = np.full((3, 3), 255)
    y = _write_map(tmp_path, px, GOOD.replace("image: m.png", "image: stale_name.pgm"), image_name="m.png")
    assert OccupancyMap.from_yaml(y).occupied.shape == (3, 3)


def test_paper_map_loads(general1_map) -> None:
    assert general1_map.occupied.shape == (1600, 1600)
    assert general1_map.resolution == 0.0625
    assert 0.001 < general1_map.occupied.mean() < 0.05  # thin walls, white inside and outside


@pytest.mark.parametrize(
    ("yaml_text", "match"),
    [
        ("image: m.png\norigin: [0, 0, 0]\n", "missing field 'resolution'"),
        ("image: m.png\nresolution: 0.1\n", "missing field 'origin'"),
        ("image: m.png\nresolution: abc\norigin: [0, 0, 0]\n", "'resolution' is not a number"),
        ("image: m.png\nresolution: -1\norigin: [0, 0, 0]\n", "'resolution' must be a positive"),
        ("image: m.png\nresolution: 0.1\norigin: [0, 0]\n", "'origin' must be a list"),
        ("image: m.png\nresolution: 0.1\norigin: [0, a, 0]\n", "'origin' must hold numbers"),
        ("- just\n- a list\n", "expected a mapping"),
        ("image: [unclosed\n", "does not parse as YAML"),
    ],
)
def test_malformed_yaml_names_file_and_field(tmp_path: Path, yaml_text: str, match: str) -> None:
    y = _write_map(tmp_path, np.full((3, 3), 255), yaml_text)
    with pytest.raises(MapError, match=match) as exc:
        OccupancyMap.from_yaml(y)
    assert str(y) in str(exc.value)


def test_missing_and_unreadable_images(tmp_path: Path) -> None:
    y = tmp_path / "m.yaml"
    y.write_text(GOOD.replace("m.png", "nothere.png"))
    with pytest.raises(MapError, match="map image not found"):
        OccupancyMap.from_yaml(y)
    (tmp_path / "m.png").write_bytes(b"this is not a png")
    with pytest.raises(MapError, match="unreadable") as exc:
        OccupancyMap.from_yaml(y)
    assert "m.png" in str(exc.value)
    with pytest.raises(MapError, match="not found"):
        OccupancyMap.from_yaml(tmp_path / "absent.yaml")


def test_round_trip_to_yaml(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    occ = rng.random((30, 40)) < 0.2
    m = OccupancyMap(occ, 0.0625, (-3.0, 4.0, 0.1))
    m.to_yaml(tmp_path / "out.yaml")
    back = OccupancyMap.from_yaml(tmp_path / "out.yaml")
    assert np.array_equal(back.occupied, occ)
    assert back.origin == pytest.approx(m.origin) and back.resolution == m.resolution


