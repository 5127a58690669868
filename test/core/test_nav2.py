"""nav2 map_server files: the occupancy values match nav2's per-pixel rule, on the shared
real maps and on synthetic images covering every mode, negate and alpha."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from irld_ros.core.errors import MapError
from irld_ros.core.maps.nav2 import MAX_IMAGE_PIXELS, is_nav2_yaml, load_nav2_map

NAV2 = Path(__file__).resolve().parents[1] / "fixtures" / "nav2"


def nav2_cell(pixel: tuple[int, ...], has_alpha: bool, mode: str, negate: bool, free: float, occupied: float) -> int:
    """One pixel by nav2_map_server's loadMapFromFile loop, written out literally (the oracle)."""
    colour = list(pixel[:3]) if len(pixel) >= 3 else [pixel[0]] * 3
    alpha = pixel[-1] if has_alpha else 255
    channels = list(colour)
    if mode == "trinary" and has_alpha:
        channels.append(255 - alpha)
    shade = sum(channels) / len(channels) / 255.0
    occ = shade if negate else 1.0 - shade
    if mode == "trinary":
        return 100 if occupied < occ else 0 if occ < free else -1
    if mode == "scale":
        if alpha != 255:
            return -1
        if occupied < occ:
            return 100
        if occ < free:
            return 0
        return int(np.rint((occ - free) / (occupied - free) * 100.0))
    percent = round(shade * 255)
    return int(percent) if 0 <= percent <= 100 else -1


def write_map(tmp_path: Path, pixels: np.ndarray, image_mode: str, **yaml_keys) -> Path:
    Image.fromarray(pixels, mode=image_mode).save(tmp_path / "m.png")
    keys = {"image": "m.png", "resolution": 0.05, "origin": [1.0, -2.0, 0.0], "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.25}
    keys |= yaml_keys
    text = "\n".join(f"{k}: {v}" for k, v in keys.items())
    (tmp_path / "m.yaml").write_text(text + "\n")
    return tmp_path / "m.yaml"


@pytest.mark.parametrize("mode", ["trinary", "scale", "raw"])
@pytest.mark.parametrize("negate", [0, 1])
@pytest.mark.parametrize("image_mode", ["L", "RGB", "RGBA"])
def test_values_follow_nav2s_rule_pixel_by_pixel(tmp_path, mode, negate, image_mode):
    rng = np.random.default_rng(3)
    shape = (6, 9) if image_mode == "L" else (6, 9, len(image_mode))
    pixels = rng.integers(0, 256, size=shape).astype(np.uint8)
    if image_mode == "RGBA":
        pixels[::2, ::3, 3] = 255  # some opaque pixels
    path = write_map(tmp_path, pixels, image_mode, mode=mode, negate=negate)
    got = load_nav2_map(path)
    flat = pixels.reshape(6, 9, -1)
    want = np.array(
        [
            [nav2_cell(tuple(int(v) for v in flat[r, c]), image_mode == "RGBA", mode, bool(negate), 0.25, 0.65) for c in range(9)]
            for r in range(6)
        ]
    )
    np.testing.assert_array_equal(got.values, want)
    assert got.resolution == 0.05 and got.origin == (1.0, -2.0, 0.0)
    np.testing.assert_array_equal(got.occupancy_grid_data.reshape(6, 9), want[::-1])


def test_shared_nav2_maps_load_with_their_geometry():
    depot = load_nav2_map(NAV2 / "depot.yaml")
    assert depot.shape == (307, 604) and depot.resolution == 0.05 and depot.mode == "trinary"
    # free_thresh 0.25: grey 205 (occ 0.196) reads as free, exactly as nav2 reads this file
    assert set(np.unique(depot.values)) == {0, 100}
    speed = load_nav2_map(NAV2 / "depot_speed.yaml")
    # scale mode, thresholds 0 and 1: grey g -> rint(100 (1 - g / 255)); black (occ = 1.0) is not > 1.0
    expected = {254: 0, 205: 20, 191: 25, 127: 50, 0: 100}
    raw = np.asarray(Image.open(NAV2 / "depot_speed.pgm"))
    for grey, value in expected.items():
        assert set(np.unique(speed.values[raw == grey])) == {value}, grey
    sandbox = load_nav2_map(NAV2 / "tb3_sandbox.yaml")  # no 'mode' key: trinary
    assert sandbox.mode == "trinary" and sandbox.origin == (-10.0, -10.0, 0.0)
    assert set(np.unique(sandbox.values)) == {-1, 0, 100}  # free_thresh 0.196: grey 205 is unknown
    warehouse = load_nav2_map(NAV2 / "warehouse.yaml")
    assert warehouse.shape == (1674, 1006) and math.isclose(warehouse.resolution, 0.03)
    assert is_nav2_yaml(NAV2 / "depot.yaml") and not is_nav2_yaml(NAV2 / "depot.pgm")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"image": "missing.png"}, "missing.png' does not exist"),
        ({"mode": "bright"}, "mode must be one of trinary, scale, raw, got 'bright'"),
        ({"resolution": 0}, "resolution must be > 0"),
        ({"origin": "[1, 2]"}, r"origin must be a list \[x, y, yaw\]"),
        ({"free_thresh": 0.9}, "thresholds must satisfy"),
        ({"negate": 3}, "negate must be 0 or 1, got 3"),
    ],
)
def test_bad_nav2_yaml_names_the_file_and_the_value(tmp_path, change, message):
    path = write_map(tmp_path, np.zeros((2, 2), dtype=np.uint8), "L", **change)
    with pytest.raises(MapError, match=message) as info:
        load_nav2_map(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_missing_key_and_oversized_image_are_refused_before_decoding(tmp_path, monkeypatch):
    path = write_map(tmp_path, np.zeros((4, 4), dtype=np.uint8), "L")
    (tmp_path / "m.yaml").write_text((tmp_path / "m.yaml").read_text().replace("free_thresh: 0.25\n", ""))
    with pytest.raises(MapError, match="the nav2 map key 'free_thresh' is missing"):
        load_nav2_map(path)
    path = write_map(tmp_path, np.zeros((40, 40), dtype=np.uint8), "L")
    monkeypatch.setattr("irld_ros.core.maps.nav2.MAX_IMAGE_PIXELS", 1000)
    with pytest.raises(MapError, match="40 x 40 pixels, more than the 1000 accepted"):
        load_nav2_map(path)
    assert MAX_IMAGE_PIXELS >= 1674 * 1006
    (tmp_path / "m.png").write_bytes(b"not an image")
    with pytest.raises(MapError, match="cannot be read"):
        load_nav2_map(path)


def test_an_image_is_bounded_by_its_decoded_bytes_not_its_pixels_alone(tmp_path):
    """A 6000 x 6000 RGB PNG is a few hundred KB on disk and 824 MiB of float64 channels: refused before decoding."""
    from PIL import Image

    Image.new("RGB", (6000, 6000), (255, 255, 255)).save(tmp_path / "big.png")
    (tmp_path / "big.yaml").write_text(
        "image: big.png\nmode: trinary\nresolution: 0.05\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.25\n"
    )
    assert (tmp_path / "big.png").stat().st_size < 2_000_000
    with pytest.raises(MapError, match=r"6000 x 6000 pixels, 3 channels\) decodes to 824 MiB, more than the 768 MiB accepted"):
        load_nav2_map(tmp_path / "big.yaml")
