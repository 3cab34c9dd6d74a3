"""ROS ``map_server`` occupancy grids: a YAML file naming a PGM or PNG image.

The YAML's flat keys (``image``, ``resolution``, ``origin``, ``negate``, the thresholds and
``mode``: ``trinary``, ``scale`` or ``raw``) are read by a small strict parser; a bad field is a
:class:`~iql_torch.world.errors.MapFormatError` naming the file, the line and the field. Each
pixel's occupancy follows ROS 1 ``map_server`` (docs/robot-maps.md tabulates the modes); an
unknown cell is blocked unless ``unknown="free"``, and the grid is the image as drawn.

Example:
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = (d / "tiny.pgm").write_bytes(b"P2\\n3 2\\n255\\n254 0 205\\n254 254 254\\n")
    >>> _ = (d / "tiny.yaml").write_text("image: tiny.pgm\\nresolution: 0.05\\norigin: [-1.0, 2.0, 0.0]\\n"
    ...                                  "negate: 0\\noccupied_thresh: 0.65\\nfree_thresh: 0.196\\n")
    >>> m = load_ros_map(d / "tiny.yaml")
    >>> print(m.to_ascii(), end="")
    .##
    ...
    >>> m.resolution, m.origin, load_ros_map(d / "tiny.yaml", unknown="free").is_free(2, 0)
    (0.05, (-1.0, 2.0, 0.0), True)
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Union

import numpy as np
import torch

from iql_torch.core.numeric import ascii_float

from .errors import MapFormatError
from .gridmap import GridMap

__all__ = ["RosMapInfo", "MODES", "ROS_SUFFIXES", "read_map_yaml", "read_occupancy", "load_ros_map"]

PathLike = Union[str, Path]

#: the ``mode`` values map_server knows
MODES = ("trinary", "scale", "raw")
#: file suffixes read as ROS map YAML files (by :func:`~iql_torch.world.load_map` too)
ROS_SUFFIXES = (".yaml", ".yml")
_REQUIRED = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
_KNOWN = _REQUIRED + ("mode",)
_UNKNOWN = ("blocked", "free")


@dataclass(frozen=True)
class RosMapInfo:
    """The fields of a ROS map YAML file, checked.

    Example:
        >>> RosMapInfo(Path("m.pgm"), 0.05, (0.0, 0.0, 0.0), False, 0.65, 0.196, "trinary").mode
        'trinary'
    """

    image: Path
    resolution: float
    origin: tuple[float, float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str = "trinary"


# ------------------------------------------------------------------------ YAML
def _scalar(text: str) -> str:
    """A plain or quoted YAML scalar without its quotes and trailing comment."""
    text = text.strip()
    if text[:1] in ("'", '"'):
        q = text[0]
        end = text.find(q, 1)
        if end < 0 or text[end + 1:].strip()[:1] not in ("", "#"):
            raise ValueError(f"unterminated or trailing text after the quoted value {text!r}")
        return text[1:end]
    return re.sub(r"\s+#.*$", "", text).strip()


def _flow_list(text: str) -> list[str] | None:
    """The items of a ``[a, b, c]`` flow list, or None when ``text`` is not one."""
    text = re.sub(r"\s+#.*$", "", text.strip())
    if not text.startswith("["):
        return None
    if not text.endswith("]"):
        raise ValueError(f"unterminated list {text!r}")
    inner = text[1:-1].strip()
    return [] if not inner else [_scalar(v) for v in inner.split(",")]


def _parse_yaml(text: str, label: str) -> dict[str, tuple[int, object]]:
    """``{key: (line, value)}``: a str, or a list of str for a list value."""
    out: dict[str, tuple[int, object]] = {}
    lines = text.splitlines()
    if lines and lines[0].startswith("\ufeff"):
        lines[0] = lines[0][1:]
    i = 0
    while i < len(lines):
        lineno, raw = i + 1, lines[i]
        i += 1
        line = raw.rstrip()
        stripped = line.strip()
        if not stripped or stripped.startswith("#") or stripped in ("---", "..."):
            continue
        if "\t" in line[: len(line) - len(line.lstrip())]:
            raise MapFormatError(label, lineno, "a tab in the indentation (YAML indents with spaces)")
        if line[:1] == " ":
            raise MapFormatError(label, lineno, f"unexpected indented line {stripped!r} (expected 'key: value')")
        m = re.match(r"^([A-Za-z_][A-Za-z0-9_]*)\s*:(?:\s+(.*))?$", line)
        if m is None:
            raise MapFormatError(label, lineno, f"expected 'key: value', got {stripped!r}")
        key, rest = m.group(1), (m.group(2) or "").strip()
        if key in out:
            raise MapFormatError(label, lineno, f"{key}: given twice (first on line {out[key][0]})")
        try:
            value: object = _flow_list(rest)
            if value is None and (not rest or rest.startswith("#")):  # a block list on the next lines
                items = []
                while i < len(lines):
                    nxt = lines[i].strip()
                    if not nxt or nxt.startswith("#"):
                        i += 1
                        continue
                    if not (lines[i][:1] in (" ", "-") and nxt.startswith("-")):
                        break
                    items.append(_scalar(nxt[1:]))
                    i += 1
                value = items if items else ""
            elif value is None:
                value = _scalar(rest)
        except ValueError as e:
            raise MapFormatError(label, lineno, f"{key}: {e}") from None
        out[key] = (lineno, value)
    return out


def _number(label: str, fields: dict, key: str, text) -> float:
    line = fields[key][0]
    try:
        if isinstance(text, list):
            raise ValueError
        v = ascii_float(text)
    except ValueError:
        raise MapFormatError(label, line, f"{key}: expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise MapFormatError(label, line, f"{key}: expected a finite number, got {text!r}")
    return v


def read_map_yaml(path: PathLike) -> RosMapInfo:
    """Read and check a ROS map YAML file (the image is not read).

    Raises MapFormatError naming the file, line and field; OSError when unreadable.

    Example:
        >>> import tempfile, pathlib
        >>> f = pathlib.Path(tempfile.mkdtemp()) / "m.yaml"
        >>> _ = f.write_text("image: m.pgm\\nresolution: 0.05\\norigin: [0, 0, 0]\\nnegate: 0\\n"
        ...                  "occupied_thresh: 0.65\\nfree_thresh: 1.5\\n")
        >>> read_map_yaml(f)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        iql_torch.world.errors.MapFormatError: ...m.yaml:6: free_thresh: expected a probability in [0, 1], got '1.5'
    """
    path = Path(path)
    label = str(path)
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise MapFormatError(label, None, "not a UTF-8 text file (a ROS map YAML file is text)") from None
    fields = _parse_yaml(text, label)
    for key, (line, _) in fields.items():
        if key not in _KNOWN:
            raise MapFormatError(label, line, f"unknown field {key!r} (a ROS map YAML has {', '.join(_KNOWN)})")
    missing = [k for k in _REQUIRED if k not in fields]
    if missing:
        raise MapFormatError(label, None, f"missing field{'s' if len(missing) > 1 else ''} {', '.join(missing)}")

    def val(key):
        return fields[key][1]

    image = val("image")
    if not isinstance(image, str) or not image:
        raise MapFormatError(label, fields["image"][0], f"image: expected a file name, got {image!r}")
    resolution = _number(label, fields, "resolution", val("resolution"))
    if resolution <= 0:
        raise MapFormatError(label, fields["resolution"][0], f"resolution: expected metres per cell > 0, "
                                                             f"got {val('resolution')!r}")
    origin = val("origin")
    if not isinstance(origin, list) or len(origin) != 3:
        raise MapFormatError(label, fields["origin"][0], f"origin: expected [x, y, yaw], got {origin!r}")
    origin_xyz = tuple(_number(label, fields, "origin", v) for v in origin)
    negate_text = val("negate")
    negate = {"0": False, "1": True, "false": False, "true": True}.get(str(negate_text).lower()) \
        if isinstance(negate_text, str) else None
    if negate is None:
        raise MapFormatError(label, fields["negate"][0], f"negate: expected 0 or 1, got {negate_text!r}")
    thresh = {}
    for key in ("occupied_thresh", "free_thresh"):
        v = _number(label, fields, key, val(key))
        if not 0.0 <= v <= 1.0:
            raise MapFormatError(label, fields[key][0], f"{key}: expected a probability in [0, 1], got {val(key)!r}")
        thresh[key] = v
    if thresh["free_thresh"] > thresh["occupied_thresh"]:
        raise MapFormatError(label, fields["free_thresh"][0], f"free_thresh {thresh['free_thresh']:g} is above "
                                                              f"occupied_thresh {thresh['occupied_thresh']:g}")
    mode = "trinary"
    if "mode" in fields:
        mode = val("mode")
        if not isinstance(mode, str) or mode.lower() not in MODES:
            raise MapFormatError(label, fields["mode"][0], f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
        mode = mode.lower()
    image_path = Path(image)
    if not image_path.is_absolute():
        image_path = path.parent / image_path
    return RosMapInfo(image_path, resolution, origin_xyz, negate, thresh["occupied_thresh"], thresh["free_thresh"],
                      mode)


# ----------------------------------------------------------------------- image
def _pgm(data: bytes, label: str) -> np.ndarray:
    """A PGM image (P2 or P5, 8 or 16 bits) as float64 shades in [0, 1], ``[H, W]``."""
    magic = data[:2]
    pos, tokens = 2, []
    while len(tokens) < 3:  # width, height, maxval; '#' comments between them
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            while pos < len(data) and data[pos:pos + 1] not in (b"\n", b"\r"):
                pos += 1
            continue
        start = pos
        while pos < len(data) and not data[pos:pos + 1].isspace() and data[pos:pos + 1] != b"#":
            pos += 1
        if start == pos:
            raise MapFormatError(label, None, "truncated PGM header (expected width, height and maxval)")
        tokens.append(data[start:pos])
    try:
        width, height, maxval = (int(t.decode("ascii")) for t in tokens)
    except (UnicodeDecodeError, ValueError):
        raise MapFormatError(label, None, f"PGM header values {[t.decode('latin-1') for t in tokens]} are not "
                                          "integers") from None
    if width < 1 or height < 1 or not 1 <= maxval <= 65535:
        raise MapFormatError(label, None, f"PGM size {width}x{height} or maxval {maxval} out of range")
    n = width * height
    if magic == b"P5":
        body = data[pos + 1:]  # one whitespace byte after maxval
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype("u1")
        if len(body) < n * dtype.itemsize:
            raise MapFormatError(label, None, f"image size mismatch: {width}x{height} needs {n * dtype.itemsize} "
                                              f"bytes of pixels, the file has {len(body)}")
        values = np.frombuffer(body, dtype=dtype, count=n).astype(np.float64)
    else:
        words = data[pos:].split()
        if len(words) != n:
            raise MapFormatError(label, None, f"image size mismatch: {width}x{height} needs {n} pixel values, "
                                              f"the file has {len(words)}")
        try:
            values = np.array([int(w) for w in words], dtype=np.float64)
        except ValueError:
            raise MapFormatError(label, None, "a PGM pixel value is not an integer") from None
    if (values > maxval).any():
        raise MapFormatError(label, None, f"a pixel value is above the PGM maxval {maxval}")
    return (values / maxval).reshape(height, width)[..., None]


def _read_image(path: Path, yaml_label: str, image_line: int | None) -> tuple[np.ndarray, np.ndarray | None]:
    """``(channels [H, W, C] shades in [0, 1] without alpha, alpha [H, W] in [0, 1] or None)``."""
    if not path.is_file():
        raise MapFormatError(yaml_label, image_line, f"image: {path} is not found")
    data = path.read_bytes()
    if data[:2] in (b"P2", b"P5"):
        return _pgm(data, str(path)), None
    try:
        from PIL import Image, UnidentifiedImageError
    except ImportError:  # pragma: no cover - Pillow is a dependency
        raise MapFormatError(str(path), None, "reading this image needs Pillow (pip install pillow)") from None
    import io

    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            if im.mode == "P":
                im = im.convert("RGBA" if "transparency" in im.info else "RGB")
            elif im.mode == "1":
                im = im.convert("L")
            elif im.mode in ("I;16", "I;16B", "I;16L", "I"):
                a = np.asarray(im, dtype=np.float64)
                return (a / (65535.0 if a.max(initial=0) > 255 else 255.0))[..., None], None
            elif im.mode not in ("L", "LA", "RGB", "RGBA"):
                im = im.convert("RGB")
            a = np.asarray(im, dtype=np.float64) / 255.0
    except (UnidentifiedImageError, OSError, ValueError) as e:
        raise MapFormatError(str(path), None, f"not a readable PGM or PNG image ({e})") from None
    if a.ndim == 2:
        a = a[..., None]
    if a.shape[-1] in (2, 4):
        return a, a[..., -1]  # alpha stays the last channel (trinary mode averages it in)
    return a, None


def read_occupancy(path: PathLike) -> tuple[torch.Tensor, RosMapInfo]:
    """``(occupancy, info)``: a ROS map's cells as ``nav_msgs/OccupancyGrid`` values.

    ``occupancy`` is int8 ``[H, W]``, row 0 the image's top row: 100 occupied, 0 free,
    -1 unknown, 1..99 the graded cells of ``scale`` mode, 0..100 as stored in ``raw``.

    Example:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> _ = (d / "m.pgm").write_bytes(b"P2 4 1 255 0 100 205 254")
        >>> _ = (d / "m.yaml").write_text("image: m.pgm\\nresolution: 1\\norigin: [0, 0, 0]\\nnegate: 0\\n"
        ...                               "occupied_thresh: 0.65\\nfree_thresh: 0.196\\nmode: scale\\n")
        >>> read_occupancy(d / "m.yaml")[0].tolist()
        [[100, 89, 1, 0]]
    """
    info = read_map_yaml(path)
    label = str(path)
    image_line = _parse_yaml(Path(path).read_text(encoding="utf-8"), label)["image"][0]
    channels, alpha = _read_image(info.image, label, image_line)
    if info.mode == "trinary" or alpha is None:
        shade = channels.mean(axis=-1)
    else:
        shade = channels[..., :-1].mean(axis=-1)
    occ = shade if info.negate else 1.0 - shade
    if info.mode == "raw":
        value = np.rint((1.0 - shade if info.negate else shade) * 255.0)
        out = np.where((value >= 0) & (value <= 100), value, -1)
    else:
        out = np.full(occ.shape, -1, dtype=np.float64)
        if info.mode == "scale":
            span = info.occupied_thresh - info.free_thresh
            ratio = (occ - info.free_thresh) / span if span > 0 else np.zeros_like(occ)
            graded = np.trunc(1.0 + 98.0 * ratio)
            out = graded if alpha is None else np.where(alpha > 0.0, graded, -1)
        out = np.where(occ < info.free_thresh, 0, out)
        out = np.where(occ > info.occupied_thresh, 100, out)
    return torch.from_numpy(out.astype(np.int8)), info


def load_ros_map(path: PathLike, *, unknown: str = "blocked", name: str | None = None) -> GridMap:
    """A ROS map as a :class:`~iql_torch.world.GridMap` with its resolution and origin.

    Occupied cells are blocked, free cells free; unknown cells (and the cells between
    the thresholds in ``scale`` and ``raw`` modes) are blocked, or free with
    ``unknown="free"``.  ``name`` defaults to the YAML file's stem.

    Example:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> _ = (d / "m.pgm").write_bytes(b"P2 3 1 255 0 254 205")
        >>> _ = (d / "m.yaml").write_text("image: m.pgm\\nresolution: 0.1\\norigin: [0, 0, 0]\\nnegate: 0\\n"
        ...                               "occupied_thresh: 0.65\\nfree_thresh: 0.196\\n")
        >>> load_ros_map(d / "m.yaml").obstacles.tolist(), load_ros_map(d / "m.yaml", unknown="free").n_free
        ([[True, False, True]], 2)
    """
    if unknown not in _UNKNOWN:
        raise ValueError(f"unknown must be one of {', '.join(_UNKNOWN)}, got {unknown!r}")
    occupancy, info = read_occupancy(path)
    if info.mode == "raw":
        pct = occupancy.to(torch.float64) / 100.0
        known = occupancy >= 0
        occupied = known & (pct > info.occupied_thresh)
        free = known & (pct < info.free_thresh)
    else:
        occupied, free = occupancy == 100, occupancy == 0
    blocked = occupied | (~free if unknown == "blocked" else torch.zeros_like(free))
    return GridMap(blocked, name=Path(path).stem if name is None else name, resolution=info.resolution,
                   origin=info.origin)
