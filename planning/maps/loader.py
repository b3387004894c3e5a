"""Loading maps and rooms.

* :func:`load_map` reads a ROS ``map_server`` map (a YAML file naming an image) with
  map_server's semantics: ``image`` relative to the YAML's folder or absolute;
  ``resolution``; ``origin`` ``[x, y, yaw]``; ``negate``; ``occupied_thresh``;
  ``free_thresh``; ``mode`` ``trinary`` (default), ``scale`` or ``raw``. Images: PGM
  (P5 binary and P2 ASCII; also P6/P3 colour) and PNG (grey, grey+alpha, RGB, RGBA,
  palette, 8 or 16 bit). A drawn floor plan is an image with the same YAML and loads
  the same way.
* :func:`load_room_geojson` reads a room given directly as a GeoJSON polygon in
  map-frame metres.

How a pixel becomes a cell (ROS 1 map_server's ``image_loader``, reproduced):

1. 16-bit samples are reduced to 8 bits (high byte), palette images expanded to RGB.
2. ``avg`` = the mean of the colour channels. With an alpha channel, ``trinary`` mode
   averages the alpha in with the colours (map_server does); ``scale`` and ``raw``
   leave it out. ``alpha`` is the last channel of a multi-channel image (for RGB
   images map_server reads the blue byte as alpha; that only matters in ``scale``).
3. ``negate``: ``avg = 255 - avg``.
4. ``raw``: the cell value is ``int(avg)``.
   Otherwise ``occ = (255 - avg) / 255``: ``occ > occupied_thresh`` is occupied
   (100), ``occ < free_thresh`` is free (0); in between is unknown (-1) in
   ``trinary``, and in ``scale`` unknown when ``alpha == 0`` else
   ``1 + 98 * (occ - free_thresh) / (occupied_thresh - free_thresh)``.

The masks of :class:`~planning.maps.occupancy.OccupancyGrid` partition the cells: value 0 is
free, 100 occupied, anything else unknown. So ``scale`` mode's partial values (1..99)
count as unknown: neither confirmed free nor confirmed occupied. In ``raw`` mode the
pixel is the occupancy value itself and the thresholds are applied to ``value / 100``
(above 100, e.g. 255 for map_server's -1, is unknown). The values of ``scale`` and
``raw`` maps are kept in ``OccupancyGrid.values``.

Every problem with the input raises :class:`~planning.errors.MapError` or
:class:`~planning.errors.RoomError`, one line naming the file, the field and the value.
"""

from __future__ import annotations

import json
import logging
import math
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
import shapely
import yaml
from numpy.typing import NDArray
from shapely.geometry import MultiPolygon, Polygon, shape

from planning.errors import MapError, RoomError
from planning.maps.occupancy import OccupancyGrid

log = logging.getLogger(__name__)

#: Images with more pixels than this are refused before decoding (configurable).
DEFAULT_MAX_PIXELS = 100_000_000

MODES = ("trinary", "scale", "raw")
_KNOWN_KEYS = {"image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh", "mode"}

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class MapMetadata:
    """The fields of a map_server YAML, validated."""

    yaml_path: Path
    image_path: Path
    resolution_m: float
    origin: tuple[float, float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str


# ----------------------------------------------------------------------------- YAML
def read_map_yaml(yaml_path: str | Path) -> MapMetadata:
    """Read and validate a map_server YAML (no image I/O beyond checking it exists)."""
    path = Path(yaml_path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MapError("no such file", file=path) from None
    except IsADirectoryError:
        raise MapError("is a directory, expected a map YAML file", file=path) from None
    except (OSError, UnicodeDecodeError) as err:
        raise MapError(f"cannot read: {err}", file=path) from err
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = getattr(err, "problem", None) or "syntax error"
        raise MapError(f"not valid YAML{where}: {problem}", file=path) from err
    if not isinstance(doc, dict):
        raise MapError(f"expected a YAML mapping of map fields, got {type(doc).__name__}", file=path)

    unknown = sorted(str(k) for k in doc if k not in _KNOWN_KEYS)
    if unknown:
        log.warning("%s: ignoring fields map_server does not read: %s", path, ", ".join(unknown))

    def need(key: str) -> Any:
        if key not in doc:
            raise MapError("missing required field", file=path, field=key)
        return doc[key]

    image = need("image")
    if not isinstance(image, str) or not image.strip():
        raise MapError("must be a file name", file=path, field="image", value=image)
    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = path.parent / image_path

    resolution = _number(need("resolution"), path, "resolution")
    if not resolution > 0:
        raise MapError("must be a positive number (metres per cell)", file=path, field="resolution", value=resolution)

    origin_raw = need("origin")
    if not (isinstance(origin_raw, (list, tuple)) and len(origin_raw) == 3):
        raise MapError("must be three numbers [x, y, yaw]", file=path, field="origin", value=origin_raw)
    origin = tuple(_number(v, path, "origin", whole=origin_raw) for v in origin_raw)

    negate_raw = doc.get("negate", 0)
    if isinstance(negate_raw, bool):
        negate = negate_raw
    elif isinstance(negate_raw, int) and negate_raw in (0, 1):
        negate = bool(negate_raw)
    else:
        raise MapError("must be 0 or 1", file=path, field="negate", value=negate_raw)

    occ = _number(doc.get("occupied_thresh", 0.65), path, "occupied_thresh")
    free = _number(doc.get("free_thresh", 0.196), path, "free_thresh")
    for key, value in (("occupied_thresh", occ), ("free_thresh", free)):
        if not 0.0 <= value <= 1.0:
            raise MapError("must be within [0, 1]", file=path, field=key, value=value)
    if not free < occ:
        raise MapError(
            f"must be less than occupied_thresh ({occ:g})", file=path, field="free_thresh", value=free
        )

    mode = doc.get("mode", "trinary")
    if not isinstance(mode, str) or mode.lower() not in MODES:
        raise MapError(f"unknown mode (expected one of {', '.join(MODES)})", file=path, field="mode", value=mode)

    return MapMetadata(
        yaml_path=path,
        image_path=image_path,
        resolution_m=resolution,
        origin=(origin[0], origin[1], origin[2]),
        negate=negate,
        occupied_thresh=occ,
        free_thresh=free,
        mode=mode.lower(),
    )


def _number(value: Any, path: Path, field: str, *, whole: Any = None) -> float:
    shown = value if whole is None else whole
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MapError("must be a number", file=path, field=field, value=shown)
    if not math.isfinite(value):
        raise MapError("must be a finite number", file=path, field=field, value=shown)
    return float(value)


# ---------------------------------------------------------------------------- images
def image_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` from the image header, without decoding the pixels."""
    try:
        with path.open("rb") as fh:
            head = fh.read(4096)
    except FileNotFoundError:
        raise MapError("image file not found", file=path) from None
    except OSError as err:
        raise MapError(f"cannot read image: {err}", file=path) from err
    if head.startswith(_PNG_SIGNATURE):
        if len(head) < 24 or head[12:16] != b"IHDR":
            raise MapError("truncated or corrupt PNG header", file=path)
        width, height = struct.unpack(">II", head[16:24])
        return int(width), int(height)
    if head[:2] in (b"P5", b"P2", b"P6", b"P3"):
        width, height, _maxval, _offset = _pnm_header(head, path)
        return width, height
    raise MapError("unsupported image format (expected PGM P5/P2 or PNG)", file=path)


def _pnm_header(data: bytes, path: Path) -> tuple[int, int, int, int]:
    """Parse a PNM header; return width, height, maxval and the data offset."""
    tokens: list[int] = []
    i = 2
    n = len(data)
    while len(tokens) < 3:
        while i < n and data[i : i + 1].isspace():
            i += 1
        if i < n and data[i : i + 1] == b"#":
            while i < n and data[i : i + 1] not in (b"\n", b"\r"):
                i += 1
            continue
        start = i
        while i < n and data[i : i + 1].isdigit():
            i += 1
        if start == i:
            raise MapError("truncated or corrupt PGM header", file=path)
        tokens.append(int(data[start:i]))
    if i >= n or not data[i : i + 1].isspace():
        raise MapError("truncated or corrupt PGM header", file=path)
    width, height, maxval = tokens
    if width <= 0 or height <= 0:
        raise MapError(f"image has no pixels ({width} x {height})", file=path)
    if not 0 < maxval < 65536:
        raise MapError(f"PGM maxval must be 1..65535, got {maxval}", file=path)
    return width, height, maxval, i + 1


def read_image(path: Path, *, max_pixels: int = DEFAULT_MAX_PIXELS) -> NDArray[np.uint8]:
    """Decode an image to uint8 ``(h, w)`` or ``(h, w, c)`` in RGB(A) channel order.

    The pixel count is checked against ``max_pixels`` from the header first.
    """
    width, height = image_size(path)
    if width * height > max_pixels:
        raise MapError(
            f"image is {width} x {height} = {width * height} pixels, over the limit of {max_pixels}"
            " (raise it with --max-pixels)",
            file=path,
        )
    try:
        data = path.read_bytes()
    except OSError as err:
        raise MapError(f"cannot read image: {err}", file=path) from err
    if data.startswith(_PNG_SIGNATURE):
        return _read_png(data, path)
    return _read_pnm(data, path)


def _read_pnm(data: bytes, path: Path) -> NDArray[np.uint8]:
    magic = data[:2]
    width, height, maxval, offset = _pnm_header(data, path)
    channels = 3 if magic in (b"P6", b"P3") else 1
    count = width * height * channels
    if magic in (b"P5", b"P6"):
        sample_bytes = 1 if maxval < 256 else 2
        need = count * sample_bytes
        body = data[offset : offset + need]
        if len(body) < need:
            raise MapError(
                f"truncated image: {len(body)} of {need} bytes of pixel data present", file=path
            )
        dtype = np.uint8 if sample_bytes == 1 else np.dtype(">u2")
        samples = np.frombuffer(body, dtype=dtype).astype(np.uint32)
    else:
        try:
            samples = np.array(data[offset:].split(), dtype=np.int64)
        except ValueError:
            raise MapError("corrupt ASCII PGM: a pixel value is not a number", file=path) from None
        if samples.size < count:
            raise MapError(f"truncated image: {samples.size} of {count} pixel values present", file=path)
        if samples.size > count:
            raise MapError(f"corrupt ASCII PGM: {samples.size - count} values beyond the image", file=path)
        if samples.min(initial=0) < 0 or samples.max(initial=0) > maxval:
            raise MapError(f"corrupt ASCII PGM: a pixel value outside 0..{maxval}", file=path)
        samples = samples.astype(np.uint32)
    if samples.max(initial=0) > maxval:
        raise MapError(f"corrupt PGM: a pixel value above maxval {maxval}", file=path)
    if maxval != 255:
        # Scale to 8 bits as image libraries do (round to nearest).
        samples = (samples * 255 + maxval // 2) // maxval
    image = samples.astype(np.uint8)
    return image.reshape(height, width) if channels == 1 else image.reshape(height, width, 3)


def _check_png_chunks(data: bytes, path: Path) -> None:
    """Walk the chunks: every chunk complete with a good CRC, IEND present."""
    pos = len(_PNG_SIGNATURE)
    n = len(data)
    while True:
        if pos + 8 > n:
            raise MapError("truncated PNG: the file ends before its IEND chunk", file=path)
        length, ctype = struct.unpack(">I4s", data[pos : pos + 8])
        end = pos + 12 + length
        if end > n:
            raise MapError(f"truncated PNG: chunk {ctype.decode('latin-1')!r} is cut short", file=path)
        crc = struct.unpack(">I", data[pos + 8 + length : end])[0]
        if zlib.crc32(data[pos + 4 : pos + 8 + length]) & 0xFFFFFFFF != crc:
            raise MapError(f"corrupt PNG: bad checksum in chunk {ctype.decode('latin-1')!r}", file=path)
        if ctype == b"IEND":
            return
        pos = end


def _read_png(data: bytes, path: Path) -> NDArray[np.uint8]:
    _check_png_chunks(data, path)
    buf = np.frombuffer(data, dtype=np.uint8)
    decoded = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if decoded is None:
        raise MapError("corrupt PNG: cannot decode the pixel data", file=path)
    image = cast(NDArray[Any], decoded)  # of 8 or 16 bits
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise MapError(f"unsupported PNG sample type {image.dtype}", file=path)
    if image.ndim == 3:
        # OpenCV decodes to BGR(A); return RGB(A) so 'last channel' means what it does
        # in map_server's byte order.
        if image.shape[2] == 3:
            image = image[:, :, ::-1]
        elif image.shape[2] == 4:
            image = image[:, :, [2, 1, 0, 3]]
        image = np.ascontiguousarray(image)
    return image


# ------------------------------------------------------------------------ occupancy
def classify(image: NDArray[np.uint8], meta: MapMetadata) -> tuple[NDArray[np.int16], bool]:
    """map_server's per-pixel rule: occupancy values (-1, 0..100) in image order.

    Returns the values and whether any value lies strictly between free and
    occupied (only possible in ``scale`` and ``raw`` modes).
    """
    if image.ndim == 2:
        channels = 1
        total = image.astype(np.uint16)
        avg_channels = 1
        alpha = None
    else:
        channels = image.shape[2]
        has_alpha = channels == 4
        avg_channels = channels if (meta.mode == "trinary" or not has_alpha) else channels - 1
        total = image[:, :, :avg_channels].astype(np.uint16).sum(axis=2, dtype=np.uint16)
        alpha = image[:, :, channels - 1]
    # Every pixel's value depends only on (sum of averaged channels, alpha == 0):
    # evaluate the rule once per possible sum with a lookup table.
    sums = np.arange(255 * avg_channels + 1, dtype=np.float64)
    avg = sums / avg_channels
    if meta.negate:
        avg = 255.0 - avg
    if meta.mode == "raw":
        lut = np.floor(avg).astype(np.int16)
        values = lut[total]
        return values, True
    occ = (255.0 - avg) / 255.0
    base = np.where(occ > meta.occupied_thresh, 100, np.where(occ < meta.free_thresh, 0, -1)).astype(np.int16)
    if meta.mode == "trinary":
        return base[total], False
    # scale mode: in-between values get a partial occupancy, unless fully transparent
    ratio = (occ - meta.free_thresh) / (meta.occupied_thresh - meta.free_thresh)
    partial = np.where(base == -1, np.floor(1 + 98 * ratio).astype(np.int16), base).astype(np.int16)
    values = partial[total]
    if alpha is not None:
        transparent = (alpha == 0) & (base[total] == -1)
        values = np.where(transparent, np.int16(-1), values)
    return values, True


def load_map(yaml_path: str | Path, *, max_pixels: int = DEFAULT_MAX_PIXELS) -> OccupancyGrid:
    """Load a map_server map (YAML + image) as an :class:`OccupancyGrid`."""
    meta = read_map_yaml(yaml_path)
    if not meta.image_path.exists():
        raise MapError("image file not found", file=meta.yaml_path, field="image", value=str(meta.image_path))
    image = read_image(meta.image_path, max_pixels=max_pixels)
    values, graded = classify(image, meta)
    if meta.mode == "raw":
        # The pixel is the occupancy value: apply the thresholds to it, as consumers do.
        scaled = values.astype(np.float32) / 100.0
        valid = (values >= 0) & (values <= 100)
        occupied = valid & (scaled > meta.occupied_thresh)
        free = valid & (scaled < meta.free_thresh)
    else:
        # trinary and scale: the thresholds were applied to the pixel already; partial
        # values (scale mode, 1..99) are neither confirmed free nor occupied.
        occupied = values == 100
        free = values == 0
    unknown = ~(occupied | free)
    return OccupancyGrid(
        free=free,
        occupied=occupied,
        unknown=unknown,
        resolution_m=meta.resolution_m,
        origin_x_m=meta.origin[0],
        origin_y_m=meta.origin[1],
        origin_yaw_rad=meta.origin[2],
        source=meta.yaml_path,
        values=values if graded else None,
    )


# -------------------------------------------------------------------------- GeoJSON
def load_room_geojson(path: str | Path, *, seed_xy: tuple[float, float] | None = None) -> Polygon:
    """A room polygon (map-frame metres) from a GeoJSON file.

    Accepts a Polygon or MultiPolygon geometry, a Feature or a FeatureCollection
    holding polygons. With several polygons, ``seed_xy`` picks the one containing it;
    without a seed several polygons are an error (no silent choice).
    """
    file = Path(path)
    polygons = _geojson_polygons(read_json(file), file)
    if not polygons:
        raise RoomError("holds no Polygon", file=file, field="geometry")
    if len(polygons) > 1:
        if seed_xy is None:
            raise RoomError(
                f"holds {len(polygons)} polygons; choose one with --seed X,Y", file=file, field="geometry"
            )
        hits = [p for p in polygons if p.covers(shapely.Point(seed_xy))]
        if not hits:
            raise RoomError("no polygon contains the seed", file=file, field="seed", value=seed_xy)
        polygons = hits[:1]
    room = polygons[0]
    if seed_xy is not None and not room.covers(shapely.Point(seed_xy)):
        raise RoomError("the seed lies outside the room polygon", file=file, field="seed", value=seed_xy)
    return room


def _geojson_polygons(doc: Any, file: Path) -> list[Polygon]:
    if not isinstance(doc, dict) or "type" not in doc:
        raise RoomError("not a GeoJSON object (no 'type')", file=file)
    kind = doc["type"]
    if kind == "FeatureCollection":
        features = doc.get("features")
        if not isinstance(features, list):
            raise RoomError("must be a list", file=file, field="features", value=features)
        out: list[Polygon] = []
        for i, feature in enumerate(features):
            if not isinstance(feature, dict) or feature.get("type") != "Feature":
                raise RoomError("not a GeoJSON Feature", file=file, field=f"features[{i}]")
            out.extend(geojson_polygons(feature.get("geometry"), file, f"features[{i}].geometry"))
        return out
    if kind == "Feature":
        return geojson_polygons(doc.get("geometry"), file, "geometry")
    return geojson_polygons(doc, file, "geometry")


def read_json(file: Path) -> Any:
    """The JSON document in ``file`` (a room or rooms file); :class:`RoomError` (one line)
    when it cannot be read or parsed."""
    try:
        return json.loads(file.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RoomError("no such file", file=file) from None
    except (OSError, UnicodeDecodeError) as err:
        raise RoomError(f"cannot read: {err}", file=file) from err
    except json.JSONDecodeError as err:
        raise RoomError(f"not valid JSON at line {err.lineno} column {err.colno}: {err.msg}", file=file) from err


def geojson_polygons(geom: Any, file: Path, field: str) -> list[Polygon]:
    """The polygons of a GeoJSON ``Polygon`` or ``MultiPolygon`` object ``geom`` (the value of
    ``field`` in ``file``), each valid, finite and of positive area; else a :class:`RoomError`
    naming the file, the field and the value."""
    if not isinstance(geom, dict):
        raise RoomError("missing geometry", file=file, field=field)
    kind = geom.get("type")
    if kind not in ("Polygon", "MultiPolygon"):
        raise RoomError("must be a Polygon or MultiPolygon", file=file, field=f"{field}.type", value=kind)
    try:
        shp = shape(geom)
    except Exception as err:  # shapely raises several types for malformed coordinates
        raise RoomError(f"malformed coordinates: {err}", file=file, field=f"{field}.coordinates") from err
    coords = shapely.get_coordinates(shp)
    if coords.size == 0:
        raise RoomError("is empty", file=file, field=field)
    if not np.isfinite(coords).all():
        raise RoomError("coordinates must be finite numbers", file=file, field=f"{field}.coordinates")
    if not shp.is_valid:
        raise RoomError(
            f"invalid polygon: {shapely.is_valid_reason(shp)}", file=file, field=f"{field}.coordinates"
        )
    if isinstance(shp, MultiPolygon):
        parts = list(shp.geoms)
    elif isinstance(shp, Polygon):
        parts = [shp]
    else:  # shape() makes what the type says
        raise RoomError("must be a Polygon or MultiPolygon", file=file, field=f"{field}.type", value=shp.geom_type)
    for part in parts:
        if part.area <= 0:
            raise RoomError("has zero area", file=file, field=field)
    return parts
