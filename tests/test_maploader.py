"""Map loading with map_server's semantics, and every bad-input path."""

from __future__ import annotations

import json
import math
import struct
import zlib
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planning.errors import MapError, RoomError
from planning.maps.loader import load_map, load_room_geojson, read_map_yaml
from planning.maps.occupancy import OccupancyGrid

from .conftest import MAPS


def write_yaml(folder: Path, name: str = "map.yaml", **fields: object) -> Path:
    doc = {
        "image": "map.pgm",
        "resolution": 0.05,
        "origin": [0.0, 0.0, 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    doc.update(fields)
    doc = {k: v for k, v in doc.items() if v is not None}
    path = folder / name
    import yaml

    path.write_text(yaml.safe_dump(doc))
    return path


def write_p5(path: Path, image: np.ndarray, maxval: int = 255) -> None:
    h, w = image.shape
    body = image.astype(">u2").tobytes() if maxval > 255 else image.astype(np.uint8).tobytes()
    path.write_bytes(f"P5\n# a comment\n{w} {h}\n{maxval}\n".encode() + body)


def write_p2(path: Path, image: np.ndarray) -> None:
    h, w = image.shape
    rows = "\n".join(" ".join(str(int(v)) for v in row) for row in image)
    path.write_text(f"P2\n{w} {h}\n255\n{rows}\n")


SAMPLE = np.array(
    [[0, 254, 205, 100], [254, 254, 0, 180], [10, 250, 254, 254]], dtype=np.uint8
)


def map_server_value(avg: float, negate: bool = False, occ_th: float = 0.65, free_th: float = 0.196) -> int:
    """The map_server trinary rule for one averaged pixel value (reference, scalar)."""
    if negate:
        avg = 255 - avg
    occ = (255 - avg) / 255.0
    if occ > occ_th:
        return 100
    if occ < free_th:
        return 0
    return -1


def masks_as_values(grid: OccupancyGrid) -> np.ndarray:
    out = np.full(grid.shape, -1, dtype=np.int16)
    out[grid.free] = 0
    out[grid.occupied] = 100
    return out


# ---------------------------------------------------------------------- fixtures
@pytest.mark.parametrize("name", ["hri_lab", "tenbenham", "small_house"])
def test_fixture_maps_load_with_trinary_classes(name: str) -> None:
    grid = load_map(MAPS / f"{name}.yaml")
    pixels = cv2.imread(str(MAPS / f"{name}.pgm"), cv2.IMREAD_UNCHANGED)
    assert pixels is not None and grid.shape == pixels.shape
    # the scans hold grey levels besides 0 / 205 / 254 (resampled crops): the rule decides
    expected = np.vectorize(map_server_value)(pixels.astype(float))
    assert np.array_equal(masks_as_values(grid), expected)
    assert grid.occupied[pixels == 0].all() and grid.free[pixels == 254].all()
    assert grid.unknown[pixels == 205].all()
    # masks partition the grid
    total = grid.free.astype(int) + grid.occupied.astype(int) + grid.unknown.astype(int)
    assert (total == 1).all()


def test_small_house_origin_and_resolution() -> None:
    grid = load_map(MAPS / "small_house.yaml")
    assert grid.resolution_m == 0.05
    # the lower-left corner of the lower-left cell is the origin
    x, y = grid.pixel_to_world(0.0, grid.height)
    assert (x, y) == pytest.approx((-12.5, -12.5))
    x, y = grid.pixel_to_world(grid.width, 0.0)
    assert (x, y) == pytest.approx((12.5, 12.5))


# ------------------------------------------------------------------ pixel rules
def test_p5_and_p2_give_the_same_grid(tmp_path: Path) -> None:
    write_p5(tmp_path / "map.pgm", SAMPLE)
    write_p2(tmp_path / "ascii.pgm", SAMPLE)
    a = load_map(write_yaml(tmp_path))
    b = load_map(write_yaml(tmp_path, "ascii.yaml", image="ascii.pgm"))
    assert np.array_equal(masks_as_values(a), masks_as_values(b))
    expected = np.vectorize(map_server_value)(SAMPLE.astype(float))
    assert np.array_equal(masks_as_values(a), expected)


def test_negate_inverts_the_rule(tmp_path: Path) -> None:
    write_p5(tmp_path / "map.pgm", SAMPLE)
    grid = load_map(write_yaml(tmp_path, negate=1))
    expected = np.vectorize(lambda v: map_server_value(v, negate=True))(SAMPLE.astype(float))
    assert np.array_equal(masks_as_values(grid), expected)
    # black is free when negated
    assert grid.free[0, 0] and grid.occupied[0, 1]


def test_thresholds_are_strict_like_map_server(tmp_path: Path) -> None:
    # occ = (255 - v) / 255; with occupied_thresh 0.6 a pixel of v = 102 has occ = 0.6 exactly
    image = np.array([[102, 101, 204, 205]], dtype=np.uint8)
    write_p5(tmp_path / "map.pgm", image)
    grid = load_map(write_yaml(tmp_path, occupied_thresh=0.6, free_thresh=0.2))
    # 102 -> occ 0.6 (not > 0.6: unknown); 101 -> occupied; 204 -> occ 0.2 (not < 0.2: unknown)
    assert masks_as_values(grid).tolist() == [[-1, 100, -1, 0]]


def test_16_bit_pgm_is_scaled_to_8_bits(tmp_path: Path) -> None:
    image16 = (SAMPLE.astype(np.uint32) * 65535 // 255).astype(np.uint16)
    write_p5(tmp_path / "map.pgm", image16, maxval=65535)
    grid = load_map(write_yaml(tmp_path))
    write_p5(tmp_path / "ref.pgm", SAMPLE)
    ref = load_map(write_yaml(tmp_path, "ref.yaml", image="ref.pgm"))
    assert np.array_equal(masks_as_values(grid), masks_as_values(ref))


def _png(tmp_path: Path, name: str, image: np.ndarray) -> Path:
    """Write a PNG from an RGB(A) or grey array (cv2 wants BGR(A))."""
    if image.ndim == 3 and image.shape[2] == 3:
        bgr = image[:, :, ::-1]
    elif image.ndim == 3 and image.shape[2] == 4:
        bgr = image[:, :, [2, 1, 0, 3]]
    else:
        bgr = image
    assert cv2.imwrite(str(tmp_path / name), np.ascontiguousarray(bgr))
    return tmp_path / name


def test_png_grey_matches_pgm(tmp_path: Path) -> None:
    _png(tmp_path, "map.png", SAMPLE)
    grid = load_map(write_yaml(tmp_path, image="map.png"))
    expected = np.vectorize(map_server_value)(SAMPLE.astype(float))
    assert np.array_equal(masks_as_values(grid), expected)


def test_png_rgb_averages_channels(tmp_path: Path) -> None:
    rgb = np.zeros((1, 4, 3), dtype=np.uint8)
    rgb[0, 0] = (255, 255, 255)  # white: free
    rgb[0, 1] = (255, 0, 0)  # red: avg 85 -> occ 0.667 -> occupied
    rgb[0, 2] = (255, 255, 0)  # yellow: avg 170 -> occ 0.333 -> unknown
    rgb[0, 3] = (250, 240, 230)  # avg 240 -> free
    _png(tmp_path, "map.png", rgb)
    grid = load_map(write_yaml(tmp_path, image="map.png"))
    assert masks_as_values(grid).tolist() == [[0, 100, -1, 0]]


def test_png_rgba_trinary_averages_alpha_in_like_map_server(tmp_path: Path) -> None:
    rgba = np.zeros((1, 2, 4), dtype=np.uint8)
    rgba[0, 0] = (255, 255, 255, 0)  # transparent white: avg (255*3+0)/4 = 191 -> occ 0.25 -> unknown
    rgba[0, 1] = (255, 255, 255, 255)  # opaque white: free
    _png(tmp_path, "map.png", rgba)
    grid = load_map(write_yaml(tmp_path, image="map.png"))
    assert masks_as_values(grid).tolist() == [[-1, 0]]


def test_scale_mode_partial_values_and_transparency(tmp_path: Path) -> None:
    rgba = np.zeros((1, 4, 4), dtype=np.uint8)
    rgba[0, 0] = (170, 170, 170, 255)  # occ 0.333: between thresholds, opaque -> partial value
    rgba[0, 1] = (170, 170, 170, 0)  # same colour, transparent -> unknown (-1)
    rgba[0, 2] = (0, 0, 0, 255)  # occupied
    rgba[0, 3] = (255, 255, 255, 255)  # free
    _png(tmp_path, "map.png", rgba)
    grid = load_map(write_yaml(tmp_path, image="map.png", mode="scale"))
    assert grid.values is not None
    occ = (255 - 170) / 255.0
    partial = math.floor(1 + 98 * (occ - 0.196) / (0.65 - 0.196))
    assert grid.values.tolist() == [[partial, -1, 100, 0]]
    # partial occupancy is neither confirmed free nor occupied
    assert grid.unknown.tolist() == [[True, True, False, False]]


def test_raw_mode_uses_pixel_as_value(tmp_path: Path) -> None:
    image = np.array([[0, 100, 255, 50, 10]], dtype=np.uint8)
    write_p5(tmp_path / "map.pgm", image)
    grid = load_map(write_yaml(tmp_path, mode="raw"))
    assert grid.values is not None and grid.values.tolist() == [[0, 100, 255, 50, 10]]
    assert grid.free.tolist() == [[True, False, False, False, True]]
    assert grid.occupied.tolist() == [[False, True, False, False, False]]
    assert grid.unknown.tolist() == [[False, False, True, True, False]]


def test_image_path_relative_to_yaml_or_absolute(tmp_path: Path) -> None:
    sub = tmp_path / "maps"
    sub.mkdir()
    write_p5(sub / "map.pgm", SAMPLE)
    rel = load_map(write_yaml(sub))
    absolute = load_map(write_yaml(tmp_path, "abs.yaml", image=str(sub / "map.pgm")))
    assert np.array_equal(rel.free, absolute.free)


# ------------------------------------------------------------------- transforms
@settings(max_examples=200, deadline=None)
@given(
    ox=st.floats(-50, 50),
    oy=st.floats(-50, 50),
    yaw=st.floats(-math.pi, math.pi),
    res=st.floats(0.01, 1.0),
    row=st.integers(0, 99),
    col=st.integers(0, 149),
)
def test_cell_world_round_trip(ox: float, oy: float, yaw: float, res: float, row: int, col: int) -> None:
    z = np.zeros((100, 150), dtype=bool)
    grid = OccupancyGrid(z, z, ~z, res, ox, oy, yaw)
    x, y = grid.cell_to_world(row, col)
    r2, c2 = grid.world_to_cell(x, y)
    assert (int(r2), int(c2)) == (row, col)
    u, v = grid.world_to_pixel(x, y)
    assert (float(u), float(v)) == pytest.approx((col + 0.5, row + 0.5), abs=1e-9)


def test_yaw_rotates_about_the_origin_corner() -> None:
    z = np.zeros((2, 4), dtype=bool)
    grid = OccupancyGrid(z, z, ~z, 1.0, 10.0, 20.0, math.pi / 2)
    # lower-left corner of the image (u=0, v=height) is the origin
    assert grid.pixel_to_world(0, 2) == pytest.approx((10.0, 20.0))
    # along the image's bottom row (+u) is the rotated x axis: +y in the world
    assert grid.pixel_to_world(4, 2) == pytest.approx((10.0, 24.0))
    # up the image (-v) is the rotated y axis: -x in the world
    assert grid.pixel_to_world(0, 0) == pytest.approx((8.0, 20.0))
    # image row 0 is the top: the largest grid-frame y
    x_top, y_top = grid.cell_to_world(0, 0)
    x_bot, y_bot = grid.cell_to_world(1, 0)
    assert x_top < x_bot  # grid y maps to world -x at yaw 90 degrees


def test_negated_yawed_map_round_trip(tmp_path: Path) -> None:
    image = np.full((20, 30), 0, dtype=np.uint8)  # negated: black is free
    image[5, 7] = 255  # negated: white is occupied
    write_p5(tmp_path / "map.pgm", image)
    grid = load_map(write_yaml(tmp_path, negate=1, origin=[1.5, -2.0, 0.7]))
    (row,), (col,) = np.nonzero(grid.occupied)
    x, y = grid.cell_to_world(row, col)
    assert tuple(int(v) for v in grid.world_to_cell(x, y)) == (5, 7)
    # the occupied cell's centre, rotated back into the grid frame
    c, s = math.cos(0.7), math.sin(0.7)
    gx = c * (x - 1.5) + s * (y + 2.0)
    gy = -s * (x - 1.5) + c * (y + 2.0)
    assert (gx, gy) == pytest.approx(((7 + 0.5) * 0.05, (20 - 5 - 0.5) * 0.05))


# -------------------------------------------------------------------- bad input
def _one_line(err: Exception) -> str:
    text = str(err)
    assert "\n" not in text
    return text


def test_missing_yaml(tmp_path: Path) -> None:
    with pytest.raises(MapError) as exc:
        load_map(tmp_path / "nope.yaml")
    assert "nope.yaml" in _one_line(exc.value) and "no such file" in str(exc.value)


def test_missing_image(tmp_path: Path) -> None:
    with pytest.raises(MapError) as exc:
        load_map(write_yaml(tmp_path, image="gone.pgm"))
    text = _one_line(exc.value)
    assert "map.yaml" in text and "image" in text and "gone.pgm" in text


def test_yaml_syntax_error(tmp_path: Path) -> None:
    path = tmp_path / "map.yaml"
    path.write_text("image: map.pgm\nresolution: [0.05\n")
    with pytest.raises(MapError) as exc:
        load_map(path)
    assert "not valid YAML" in _one_line(exc.value)


def test_yaml_not_a_mapping(tmp_path: Path) -> None:
    path = tmp_path / "map.yaml"
    path.write_text("- just\n- a list\n")
    with pytest.raises(MapError, match="mapping"):
        load_map(path)


@pytest.mark.parametrize(
    ("fields", "field", "value"),
    [
        ({"resolution": 0}, "resolution", "0"),
        ({"resolution": -0.05}, "resolution", "-0.05"),
        ({"resolution": "fine"}, "resolution", "'fine'"),
        ({"resolution": None}, "resolution", None),
        ({"origin": [0, 0]}, "origin", "[0, 0]"),
        ({"origin": [0, 0, "x"]}, "origin", "[0, 0, 'x']"),
        ({"origin": "0 0 0"}, "origin", "'0 0 0'"),
        ({"occupied_thresh": 1.5}, "occupied_thresh", "1.5"),
        ({"free_thresh": -0.1}, "free_thresh", "-0.1"),
        ({"free_thresh": 0.7}, "free_thresh", "0.7"),
        ({"free_thresh": 0.65}, "free_thresh", "0.65"),
        ({"mode": "fancy"}, "mode", "'fancy'"),
        ({"negate": 2}, "negate", "2"),
        ({"image": 5}, "image", "5"),
    ],
)
def test_bad_fields_name_file_field_and_value(
    tmp_path: Path, fields: dict[str, Any], field: str, value: str | None
) -> None:
    write_p5(tmp_path / "map.pgm", SAMPLE)
    with pytest.raises(MapError) as exc:
        load_map(write_yaml(tmp_path, **fields))
    text = _one_line(exc.value)
    assert "map.yaml" in text
    assert field in text
    if value is not None:
        assert value in text
    else:
        assert "missing" in text


def test_truncated_pgm(tmp_path: Path) -> None:
    write_p5(tmp_path / "map.pgm", SAMPLE)
    data = (tmp_path / "map.pgm").read_bytes()
    (tmp_path / "map.pgm").write_bytes(data[:-3])
    with pytest.raises(MapError) as exc:
        load_map(write_yaml(tmp_path))
    assert "truncated" in _one_line(exc.value) and "map.pgm" in str(exc.value)


def test_truncated_ascii_pgm(tmp_path: Path) -> None:
    (tmp_path / "map.pgm").write_text("P2\n3 2\n255\n0 254 205 0\n")
    with pytest.raises(MapError, match="truncated"):
        load_map(write_yaml(tmp_path))


def test_corrupt_header(tmp_path: Path) -> None:
    (tmp_path / "map.pgm").write_bytes(b"P5\nabc def\n255\n")
    with pytest.raises(MapError, match="header"):
        load_map(write_yaml(tmp_path))


def test_unsupported_or_garbage_image(tmp_path: Path) -> None:
    (tmp_path / "map.pgm").write_bytes(b"GIF89a not a map")
    with pytest.raises(MapError, match="unsupported image format"):
        load_map(write_yaml(tmp_path))


def test_truncated_png(tmp_path: Path) -> None:
    path = _png(tmp_path, "map.png", np.full((40, 40), 254, dtype=np.uint8))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(MapError) as exc:
        load_map(write_yaml(tmp_path, image="map.png"))
    assert "truncated PNG" in _one_line(exc.value)


def test_png_with_bad_checksum(tmp_path: Path) -> None:
    path = _png(tmp_path, "map.png", np.full((40, 40), 254, dtype=np.uint8))
    data = bytearray(path.read_bytes())
    data[40] ^= 0xFF  # inside the first data chunk
    path.write_bytes(bytes(data))
    with pytest.raises(MapError, match="corrupt PNG"):
        load_map(write_yaml(tmp_path, image="map.png"))


def test_image_over_the_pixel_cap_is_refused_from_the_header(tmp_path: Path) -> None:
    # A header claiming 100000 x 100000 pixels with no data: refused before decoding.
    (tmp_path / "map.pgm").write_bytes(b"P5\n100000 100000\n255\n")
    with pytest.raises(MapError) as exc:
        load_map(write_yaml(tmp_path))
    assert "over the limit" in _one_line(exc.value)
    # A PNG header is read the same way.
    ihdr = struct.pack(">IIBBBBB", 50000, 50000, 8, 0, 0, 0, 0)
    chunk = struct.pack(">I", len(ihdr)) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    (tmp_path / "big.png").write_bytes(b"\x89PNG\r\n\x1a\n" + chunk)
    with pytest.raises(MapError, match="over the limit"):
        load_map(write_yaml(tmp_path, "big.yaml", image="big.png"))
    # and the cap is configurable
    write_p5(tmp_path / "small.pgm", SAMPLE)
    with pytest.raises(MapError, match="over the limit of 5"):
        load_map(write_yaml(tmp_path, "small.yaml", image="small.pgm"), max_pixels=5)


def test_unknown_yaml_keys_are_reported_not_fatal(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    write_p5(tmp_path / "map.pgm", SAMPLE)
    load_map(write_yaml(tmp_path, colour="blue"))
    assert "colour" in caplog.text


def test_defaults_for_optional_fields(tmp_path: Path) -> None:
    write_p5(tmp_path / "map.pgm", SAMPLE)
    meta = read_map_yaml(write_yaml(tmp_path, negate=None, occupied_thresh=None, free_thresh=None))
    assert (meta.negate, meta.occupied_thresh, meta.free_thresh, meta.mode) == (False, 0.65, 0.196, "trinary")


# --------------------------------------------------------------------- GeoJSON
def test_hri_lab_polygon_loads() -> None:
    room = load_room_geojson(MAPS / "hri_lab_polygon.geojson")
    assert room.is_valid
    assert room.area == pytest.approx(85.1, abs=0.1)
    # the provenance note counts 661 coordinates (the closing one included)
    assert len(room.exterior.coords) == 661


def _geojson(tmp_path: Path, doc: object) -> Path:
    path = tmp_path / "room.geojson"
    path.write_text(json.dumps(doc))
    return path


def test_geojson_bare_polygon_and_feature(tmp_path: Path) -> None:
    ring = [[0, 0], [4, 0], [4, 3], [0, 3], [0, 0]]
    assert load_room_geojson(_geojson(tmp_path, {"type": "Polygon", "coordinates": [ring]})).area == 12
    feature = {"type": "Feature", "properties": {}, "geometry": {"type": "Polygon", "coordinates": [ring]}}
    assert load_room_geojson(_geojson(tmp_path, feature)).area == 12


def test_geojson_multipolygon_needs_a_seed(tmp_path: Path) -> None:
    a = [[[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]]]
    b = [[[5, 0], [8, 0], [8, 2], [5, 2], [5, 0]]]
    path = _geojson(tmp_path, {"type": "MultiPolygon", "coordinates": [a, b]})
    with pytest.raises(RoomError, match="2 polygons"):
        load_room_geojson(path)
    assert load_room_geojson(path, seed_xy=(6, 1)).area == 6
    with pytest.raises(RoomError, match="no polygon contains the seed"):
        load_room_geojson(path, seed_xy=(3.5, 1))


@pytest.mark.parametrize(
    ("doc", "needle"),
    [
        ({"type": "Point", "coordinates": [0, 0]}, "Polygon or MultiPolygon"),
        ({"type": "Polygon", "coordinates": [[[0, 0], [2, 2], [2, 0], [0, 2], [0, 0]]]}, "invalid polygon"),
        ({"type": "Polygon", "coordinates": "nope"}, "malformed coordinates"),
        ({"type": "FeatureCollection", "features": []}, "no Polygon"),
        ({"nothing": 1}, "not a GeoJSON object"),
        ([1, 2], "not a GeoJSON object"),
    ],
)
def test_geojson_bad_input(tmp_path: Path, doc: object, needle: str) -> None:
    with pytest.raises(RoomError) as exc:
        load_room_geojson(_geojson(tmp_path, doc))
    text = _one_line(exc.value)
    assert needle in text and "room.geojson" in text


def test_geojson_not_json(tmp_path: Path) -> None:
    path = tmp_path / "room.geojson"
    path.write_text("{ not json")
    with pytest.raises(RoomError, match="not valid JSON at line 1"):
        load_room_geojson(path)


def test_an_error_line_shows_a_long_path_whole_and_cuts_other_long_values_in_the_middle() -> None:
    from planning.errors import TEXT_LIMIT, VALUE_LIMIT, InputError

    path = "/srv/uvc/sites/st-marys-hospital/ward-3b/night-rounds/missions/isolation-room-12/maps/room.yaml"
    assert len(path) > VALUE_LIMIT
    line = str(InputError("cannot be read", file=path, field="image", value=path))
    assert f"'{path}'" in line  # a path up to TEXT_LIMIT, whole
    long_text = "a" * (2 * TEXT_LIMIT) + "/the_file.yaml"
    shown = str(InputError("bad", field="x", value=long_text))
    assert "a...a" in shown and "/the_file.yaml'" in shown and len(shown) < TEXT_LIMIT + 40  # cut in the middle
    numbers = list(range(1000))
    shown = str(InputError("bad", field="x", value=numbers))
    assert "[0, 1, 2" in shown and "998, 999]" in shown and len(shown) < VALUE_LIMIT + 40
