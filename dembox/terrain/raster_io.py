"""Elevation rasters: ESRI ASCII grids (.asc) and GeoTIFF (.tif, .tiff).

read_raster(path)                       -> (values (nrows, ncols) float64, NaN = no-data; GridGeoref)
write_raster(path, values, georef, ...) results on the grid of a raster, .asc or .tif by suffix
read_grid(path, ...)                    -> TerrainSurface (a [[supports]] type = "grid")

Registration: a raster's values are samples at the centres of its cells (GridGeoref).  An
ESRI grid's xllcorner/yllcorner are the outer corner of the lower-left cell, xllcenter/
yllcenter its centre.  A GeoTIFF's raster space is mapped by ModelPixelScale + ModelTiepoint
or by a ModelTransformation without rotation; with GTRasterTypeGeoKey = RasterPixelIsArea
(1, the default) raster point (0, 0) is the outer corner of the first pixel, with
RasterPixelIsPoint (2) its centre (GDAL's reading of both).

Triangulation (read_grid): the vertices are the valid samples (every sample that is a corner
of a quad of 4 valid samples, in row-major order); each such quad, between samples (r, c),
(r + 1, c), (r + 1, c + 1), (r, c + 1), is cut along its (r, c)-(r + 1, c + 1) diagonal
(north-west to south-east on the map) into

    T0 = [(r, c), (r + 1, c), (r + 1, c + 1)]     (right angle at (r + 1, c))
    T1 = [(r, c), (r + 1, c + 1), (r, c + 1)]     (right angle at (r, c + 1))

in this order, quads in row-major order: counter-clockwise seen from above (normal +y).
A quad with a no-data sample is a hole.  With a material raster, each triangle takes the
code of the cell its centroid lies in, which is the cell of its right-angle corner.

Everything is vectorized: a 2000 x 2000 raster loads in a few seconds.  No numba.
"""
from __future__ import annotations

import hashlib
import io
import math
import os
from pathlib import Path

import numpy as np

from .errors import TerrainError, is_float as _is_float, read_bytes
from .surface import GridGeoref, TerrainSurface

SUFFIXES = (".asc", ".tif", ".tiff")

# GeoTIFF tags and keys
TAG_PIXEL_SCALE = 33550
TAG_TIEPOINT = 33922
TAG_TRANSFORMATION = 34264
TAG_GEOKEYS = 34735
TAG_GEODOUBLES = 34736
TAG_GEOASCII = 34737
TAG_GDAL_NODATA = 42113
KEY_MODEL_TYPE = 1024          # GTModelTypeGeoKey: 1 projected, 2 geographic, 3 geocentric
KEY_RASTER_TYPE = 1025         # GTRasterTypeGeoKey: 1 RasterPixelIsArea, 2 RasterPixelIsPoint
PIXEL_IS_AREA, PIXEL_IS_POINT = 1, 2
USER_DEFINED = 32767
#: written when the georeference has no geokeys of its own (an .asc input): no CRS
MINIMAL_GEOKEYS = (1, 1, 0, 2, KEY_MODEL_TYPE, 0, 1, USER_DEFINED, KEY_RASTER_TYPE, 0, 1, PIXEL_IS_AREA)

ASC_KEYS = ("ncols", "nrows", "xllcorner", "xllcenter", "yllcorner", "yllcenter", "cellsize",
            "dx", "dy", "nodata_value")


def _fmt(x: float) -> str:
    return repr(float(x))


# --------------------------------------------------------------------------- reading
def read_raster(path, key: str = "file") -> tuple[np.ndarray, GridGeoref]:
    """(values, georef) of an .asc or .tif raster: values (nrows, ncols) float64 with NaN at
    the no-data cells (those equal to the declared no-data value, and NaN cells); row 0 is
    the northernmost row.  TerrainError on any problem (naming the file and line / tag)."""
    values, georef, _ = _read(path, key)
    return values, georef


def _read(path, key: str = "file") -> tuple[np.ndarray, GridGeoref, str]:
    p = os.fspath(path)
    suffix = Path(p).suffix.lower()
    if suffix not in SUFFIXES:
        raise TerrainError("a raster file ending in " + ", ".join(SUFFIXES) + " (ESRI ASCII grid or GeoTIFF)",
                           f"{p} (suffix '{Path(p).suffix}')", key)
    data = read_bytes(p, key)
    sha = hashlib.sha256(data).hexdigest()
    if suffix == ".asc":
        values, georef = _parse_asc(data, p, key)
    else:
        values, georef = _parse_tif(data, p, key)
    return values, georef, sha


def _parse_asc(data: bytes, p: str, key: str) -> tuple[np.ndarray, GridGeoref]:
    text = data.decode("utf-8", errors="replace")
    header: dict[str, tuple[str, int]] = {}
    pos, line = 0, 0
    n = len(text)
    while pos < n:
        nl = text.find("\n", pos)
        end = n if nl < 0 else nl
        raw = text[pos:end]
        toks = raw.split()
        if toks and not (toks[0][0].isalpha() and toks[0].lower() not in ("nan", "inf", "-inf", "+inf")):
            break                                   # the first data line
        line += 1
        pos = end + 1
        if not toks:
            continue
        k = toks[0].lower()
        if k not in ASC_KEYS:
            raise TerrainError("an ESRI ASCII grid header key (" + ", ".join(ASC_KEYS) + ")",
                               f"{p} line {line}: '{toks[0]}'", key)
        if len(toks) != 2:
            raise TerrainError(f"'{toks[0]} <value>' in the ESRI ASCII grid header",
                               f"{p} line {line}: {raw.strip()!r}", key)
        if k in header:
            raise TerrainError(f"each header key once (line {header[k][1]} has '{k}')",
                               f"{p} line {line}: '{toks[0]}' again", key)
        header[k] = (toks[1], line)
    first_data_line = line + 1

    def need(k: str) -> tuple[str, int]:
        if k not in header:
            raise TerrainError(f"an ESRI ASCII grid header with '{k}'", f"{p}: no '{k}' line before the values "
                               f"(line {first_data_line})", key)
        return header[k]

    def integer(k: str) -> int:
        s, ln = need(k)
        try:
            v = int(s)
        except ValueError:
            raise TerrainError(f"'{k}': an integer >= 1", f"{p} line {ln}: {s!r}", key) from None
        if v < 1:
            raise TerrainError(f"'{k}': an integer >= 1", f"{p} line {ln}: {v}", key)
        return v

    def number(k: str) -> tuple[float, int]:
        s, ln = need(k)
        try:
            v = float(s)
        except ValueError:
            raise TerrainError(f"'{k}': a number", f"{p} line {ln}: {s!r}", key) from None
        if not math.isfinite(v):
            raise TerrainError(f"'{k}': a finite number", f"{p} line {ln}: {s!r}", key)
        return v, ln

    ncols, nrows = integer("ncols"), integer("nrows")
    if "cellsize" in header:
        for k in ("dx", "dy"):
            if k in header:
                raise TerrainError("either cellsize or dx and dy", f"{p} line {header[k][1]}: '{k}' as well as "
                                   f"cellsize (line {header['cellsize'][1]})", key)
        dx, ln = number("cellsize")
        dy, lny = dx, ln
        names = ("cellsize", "cellsize")
    else:
        if "dx" not in header and "dy" not in header:
            raise TerrainError("an ESRI ASCII grid header with 'cellsize' (or 'dx' and 'dy')",
                               f"{p}: neither before the values (line {first_data_line})", key)
        dx, ln = number("dx")
        dy, lny = number("dy")
        names = ("dx", "dy")
    for v, where, nm in ((dx, ln, names[0]), (dy, lny, names[1])):
        if not v > 0.0:
            raise TerrainError("a positive cell size", f"{p} line {where}: {nm} {v!r}", key)
    xs = [k for k in ("xllcorner", "xllcenter") if k in header]
    ys = [k for k in ("yllcorner", "yllcenter") if k in header]
    for both, axis in ((xs, "x"), (ys, "y")):
        if len(both) == 2:
            raise TerrainError(f"either {axis}llcorner or {axis}llcenter",
                               f"{p} lines {header[both[0]][1]} and {header[both[1]][1]}: both", key)
        if not both:
            raise TerrainError(f"an ESRI ASCII grid header with '{axis}llcorner' (or '{axis}llcenter')",
                               f"{p}: neither before the values (line {first_data_line})", key)
    x0, _ = number(xs[0])
    y0, _ = number(ys[0])
    west = x0 - (0.5 * dx if xs[0] == "xllcenter" else 0.0)
    south = y0 - (0.5 * dy if ys[0] == "yllcenter" else 0.0)
    nodata = None
    if "nodata_value" in header:
        nodata, _ = number("nodata_value")

    body = text[pos:]
    tokens = body.split()
    count = nrows * ncols
    if len(tokens) != count:
        if len(tokens) < count:
            found = (f"{p}: {len(tokens)} values from line {first_data_line} to the end "
                     f"(the file stops at row {len(tokens) // ncols}, col {len(tokens) % ncols})")
        else:
            ln, _ = _token_line(body, count, first_data_line)
            found = f"{p} line {ln}: value {count + 1} (one more than nrows x ncols)"
        raise TerrainError(f"nrows x ncols = {nrows} x {ncols} = {count} values after the header", found, key)
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError:
        k = next(i for i, t in enumerate(tokens) if not _is_float(t))
        ln, _ = _token_line(body, k, first_data_line)
        r, c = divmod(k, ncols)
        raise TerrainError("a number in every cell", f"{p} line {ln}: {tokens[k]!r} at cell row {r}, col {c}",
                           key) from None
    del tokens
    values = values.reshape(nrows, ncols)
    bad = np.isinf(values)
    if bad.any():
        k = int(np.flatnonzero(bad.ravel())[0])
        ln, _ = _token_line(body, k, first_data_line)
        r, c = divmod(k, ncols)
        raise TerrainError("a finite number (or the no-data value) in every cell",
                           f"{p} line {ln}: {float(values[r, c])!r} at cell row {r}, col {c}", key)
    if nodata is not None:
        values[values == nodata] = np.nan
    prj = None
    prj_path = Path(p).with_suffix(".prj")
    if prj_path.is_file():
        try:
            prj = prj_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            prj = None
    georef = GridGeoref(nrows=nrows, ncols=ncols, west=west, north=south + nrows * dy, dx=dx, dy=dy,
                        nodata=nodata, fmt="asc", prj=prj)
    return values, georef


def _token_line(body: str, k: int, first_line: int) -> tuple[int, int]:
    """(line number, column of the token) of the k-th whitespace-separated token of body
    (slow: only for error messages)."""
    seen = 0
    for i, ln in enumerate(body.splitlines()):
        toks = ln.split()
        if seen + len(toks) > k:
            return first_line + i, k - seen
        seen += len(toks)
    return first_line + max(0, len(body.splitlines()) - 1), 0


def _tag(page, code):
    t = page.tags.get(code)
    return None if t is None else t.value


def geokeys(directory, doubles=None, ascii=None) -> dict[int, object]:
    """{key id: value} of a GeoKeyDirectoryTag (values from the tag itself, GeoDoubleParams
    or GeoAsciiParams)."""
    d = [int(x) for x in directory or ()]
    out: dict[int, object] = {}
    if len(d) < 4:
        return out
    for i in range(d[3]):
        j = 4 + 4 * i
        if j + 4 > len(d):
            break
        kid, loc, cnt, val = d[j:j + 4]
        if loc == 0:
            out[kid] = val
        elif loc == TAG_GEODOUBLES and doubles is not None:
            vals = tuple(doubles[val:val + cnt])
            out[kid] = vals[0] if cnt == 1 else vals
        elif loc == TAG_GEOASCII and ascii is not None:
            out[kid] = str(ascii[val:val + cnt]).rstrip("|\x00")
    return out


def _parse_tif(data: bytes, p: str, key: str) -> tuple[np.ndarray, GridGeoref]:
    import tifffile

    try:
        with tifffile.TiffFile(io.BytesIO(data)) as tif:
            if not tif.pages:
                raise TerrainError("a GeoTIFF with one image", f"{p}: no image", key)
            page = tif.pages[0]
            try:
                arr = page.asarray()
            except (KeyError, ValueError, NotImplementedError, RuntimeError) as e:
                raise TerrainError("a GeoTIFF tifffile can decode (uncompressed, deflate or packbits; "
                                   "LZW and others need the imagecodecs package)",
                                   f"{p}: {e}", key) from None
            scale = _tag(page, TAG_PIXEL_SCALE)
            tie = _tag(page, TAG_TIEPOINT)
            trans = _tag(page, TAG_TRANSFORMATION)
            keys = _tag(page, TAG_GEOKEYS)
            doubles = _tag(page, TAG_GEODOUBLES)
            asc = _tag(page, TAG_GEOASCII)
            nod = _tag(page, TAG_GDAL_NODATA)
    except TerrainError:
        raise
    except Exception as e:      # tifffile.TiffFileError and whatever a broken file raises
        raise TerrainError("a readable GeoTIFF file", f"{p}: {type(e).__name__}: {e}", key) from None
    arr = np.asarray(arr)
    if arr.ndim == 3 and 1 in arr.shape:
        arr = arr.reshape([s for s in arr.shape if s != 1] if arr.shape.count(1) < 3 else (1, 1))
    if arr.ndim != 2:
        raise TerrainError("a single-band raster (one value per cell)", f"{p}: an image of shape {arr.shape}",
                           key)
    if arr.dtype.kind not in "iuf":
        raise TerrainError("a raster of integers or floats", f"{p}: values of type {arr.dtype}", key)
    gk = geokeys(keys, doubles, asc)
    if gk.get(KEY_MODEL_TYPE) == 2:
        raise TerrainError("a raster in a projected coordinate system (easting, northing in m)",
                           f"{p}: GTModelTypeGeoKey = 2 (geographic: longitude, latitude in degrees); "
                           "reproject it (gdalwarp -t_srs EPSG:<UTM zone>)", key)
    raster_type = int(gk.get(KEY_RASTER_TYPE, PIXEL_IS_AREA))
    if raster_type not in (PIXEL_IS_AREA, PIXEL_IS_POINT):
        raise TerrainError("GTRasterTypeGeoKey 1 (RasterPixelIsArea) or 2 (RasterPixelIsPoint)",
                           f"{p}: {raster_type}", key)
    nrows, ncols = arr.shape
    if trans is not None:
        m = [float(x) for x in trans]
        if len(m) < 16:
            raise TerrainError("a ModelTransformationTag (34264) of 16 numbers", f"{p}: {len(m)}", key)
        a, b, d, e, f, h = m[0], m[1], m[3], m[4], m[5], m[7]
        if b != 0.0 or e != 0.0:
            raise TerrainError("a north-up raster (ModelTransformationTag without rotation or shear: "
                               "terms [0][1] and [1][0] zero)",
                               f"{p}: a rotated raster (ModelTransformationTag terms {b!r}, {e!r}); "
                               "resample it north-up first (gdalwarp)", key)
        dx, dy, x_tie, y_tie, i_tie, j_tie = a, -f, d, h, 0.0, 0.0
        what = "ModelTransformationTag (34264)"
    elif scale is not None and tie is not None:
        s = [float(x) for x in scale]
        t = [float(x) for x in tie]
        if len(s) < 2 or len(t) < 6:
            raise TerrainError("a ModelPixelScaleTag of 3 and a ModelTiepointTag of 6 numbers",
                               f"{p}: {len(s)} and {len(t)}", key)
        if len(t) > 6:
            raise TerrainError("a raster georeferenced by one tie point and a pixel scale",
                               f"{p}: {len(t) // 6} tie points (ground control points); warp it first "
                               "(gdalwarp)", key)
        dx, dy = s[0], s[1]
        i_tie, j_tie, x_tie, y_tie = t[0], t[1], t[3], t[4]
        what = "ModelPixelScaleTag (33550)"
    else:
        raise TerrainError("a GeoTIFF with a georeference (ModelPixelScaleTag 33550 and ModelTiepointTag "
                           "33922, or ModelTransformationTag 34264)", f"{p}: none of these tags (a plain TIFF)",
                           key)
    for v, nm in ((dx, "x"), (dy, "y")):
        if not (math.isfinite(v) and v > 0.0):
            raise TerrainError("a positive cell size (a north-up raster: y pixel scale > 0 in "
                               "ModelPixelScale, < 0 in ModelTransformation)",
                               f"{p}: {what} {nm} cell size {v!r}", key)
    west = x_tie - i_tie * dx
    north = y_tie + j_tie * dy
    if raster_type == PIXEL_IS_POINT:          # raster point (0, 0) is the first pixel's centre
        west -= 0.5 * dx
        north += 0.5 * dy
    nodata = None
    if nod is not None:
        s = str(nod).strip().rstrip("\x00").strip()
        try:
            nodata = float(s)
        except ValueError:
            raise TerrainError("a number in the GDAL_NODATA tag (42113)", f"{p}: {s!r}", key) from None
    values = arr.astype(np.float64)
    if nodata is not None and not math.isnan(nodata):
        values[values == nodata] = np.nan
    bad = np.isinf(values)
    if bad.any():
        r, c = (int(x) for x in np.argwhere(bad)[0])
        raise TerrainError("a finite number (or the no-data value) in every cell",
                           f"{p}: {float(values[r, c])!r} at cell row {r}, col {c}", key)
    tags = {}
    for code, v in ((TAG_GEOKEYS, keys), (TAG_GEODOUBLES, doubles), (TAG_GEOASCII, asc)):
        if v is not None:
            tags[code] = tuple(v) if not isinstance(v, str) else v
    georef = GridGeoref(nrows=int(nrows), ncols=int(ncols), west=float(west), north=float(north),
                        dx=float(dx), dy=float(dy), nodata=nodata, fmt="tif", geotiff_tags=tags)
    return values, georef


# --------------------------------------------------------------------------- writing
def write_raster(path, values, georef: GridGeoref, nodata: float = -9999.0, *,
                 dtype=np.float64, compress: bool = False) -> Path:
    """Write `values` (nrows, ncols), row 0 north, on the grid of `georef`: an ESRI ASCII grid
    for a .asc path, a GeoTIFF for .tif / .tiff.  NaN (and inf) cells are written as `nodata`.

    The GeoTIFF carries ModelPixelScale + ModelTiepoint for the grid, GDAL_NODATA, and the
    input's geokeys (GeoKeyDirectory, GeoDoubleParams, GeoAsciiParams: its CRS) when the
    georeference came from a GeoTIFF, else a minimal key directory (no CRS, user-defined
    model type, RasterPixelIsArea): it lies on the input raster in QGIS.  An .asc georeference
    read with a .prj beside it gets the same .prj beside an .asc output.  `dtype`: of the
    GeoTIFF's samples (float64 by default: values read back exactly); `compress`: deflate.
    Returns the path written."""
    out_path = Path(os.fspath(path))
    suffix = out_path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"{out_path}: expected a raster file name ending in {', '.join(SUFFIXES)}, "
                         f"found suffix '{out_path.suffix}'")
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (georef.nrows, georef.ncols):
        raise ValueError(f"{out_path}: expected values of shape (nrows, ncols) = ({georef.nrows}, {georef.ncols}), "
                         f"found {v.shape}")
    nodata = float(nodata)
    if not math.isfinite(nodata):
        raise ValueError(f"{out_path}: expected a finite no-data value, found {nodata!r}")
    v = np.where(np.isfinite(v), v, nodata)
    if suffix == ".asc":
        _write_asc(out_path, v, georef, nodata)
    else:
        _write_tif(out_path, v, georef, nodata, dtype, compress)
    return out_path


def _write_asc(path: Path, v: np.ndarray, g: GridGeoref, nodata: float) -> None:
    head = [f"ncols {g.ncols}", f"nrows {g.nrows}", f"xllcorner {_fmt(g.west)}",
            f"yllcorner {_fmt(g.north - g.nrows * g.dy)}"]
    if g.dx == g.dy:
        head.append(f"cellsize {_fmt(g.dx)}")
    else:
        head += [f"dx {_fmt(g.dx)}", f"dy {_fmt(g.dy)}"]
    head.append(f"NODATA_value {_fmt(nodata)}")
    with open(path, "w", encoding="ascii", newline="\n") as fh:
        fh.write("\n".join(head) + "\n")
        for row in v.tolist():
            fh.write(" ".join(map(repr, row)) + "\n")
    if g.prj:
        path.with_suffix(".prj").write_text(g.prj, encoding="utf-8")


def _write_tif(path: Path, v: np.ndarray, g: GridGeoref, nodata: float, dtype, compress: bool) -> None:
    import tifffile

    tags = dict(g.geotiff_tags or {})
    keys = tuple(int(x) for x in tags.get(TAG_GEOKEYS, ())) or MINIMAL_GEOKEYS
    gk = geokeys(keys)
    point = int(gk.get(KEY_RASTER_TYPE, PIXEL_IS_AREA)) == PIXEL_IS_POINT
    x_tie = g.west + (0.5 * g.dx if point else 0.0)
    y_tie = g.north - (0.5 * g.dy if point else 0.0)
    extratags = [
        (TAG_PIXEL_SCALE, "d", 3, (float(g.dx), float(g.dy), 0.0), True),
        (TAG_TIEPOINT, "d", 6, (0.0, 0.0, 0.0, float(x_tie), float(y_tie), 0.0), True),
        (TAG_GEOKEYS, "H", len(keys), keys, True),
    ]
    if TAG_GEOKEYS in tags and TAG_GEODOUBLES in tags:
        d = tuple(float(x) for x in tags[TAG_GEODOUBLES])
        extratags.append((TAG_GEODOUBLES, "d", len(d), d, True))
    if TAG_GEOKEYS in tags and TAG_GEOASCII in tags:
        extratags.append((TAG_GEOASCII, "s", 0, str(tags[TAG_GEOASCII]), True))
    extratags.append((TAG_GDAL_NODATA, "s", 0, f"{nodata:.17g}", True))
    tifffile.imwrite(path, np.ascontiguousarray(v.astype(dtype)), photometric="minisblack", metadata=None,
                     extratags=extratags, compression="zlib" if compress else None)


# --------------------------------------------------------------------------- terrain
def read_grid(path, *, name: str, material: str, radius: float,
              origin=(0.0, 0.0, 0.0), material_file=None, materials=None) -> TerrainSurface:
    """The triangulated surface of an elevation raster (see the module docstring).

    origin:        map point (E, Z, N) subtracted: x = E - origin[0], y = Z - origin[1],
                   z = -(N - origin[2])
    material_file: a raster of integer material codes on the same grid (or None)
    materials:     {code (str or int): material name}; cells of other codes, no-data cells and
                   every cell without material_file take `material`
    """
    p = os.fspath(path)
    elev, georef, sha = _read(p, "file")
    origin = tuple(float(x) for x in origin)
    georef = _replace(georef, origin=origin)
    nrows, ncols = elev.shape
    if nrows < 2 or ncols < 2:
        raise TerrainError("a raster of at least 2 x 2 cells (one quad of samples)",
                           f"{p}: {nrows} x {ncols} cells (nrows x ncols)", "file")
    valid = np.isfinite(elev)
    holes = int(valid.size - np.count_nonzero(valid))
    if holes == valid.size:
        raise TerrainError("a raster with valid cells", f"{p}: every one of its {valid.size} cells is "
                           f"no-data (NODATA {georef.nodata!r})", "file")
    quad = valid[:-1, :-1] & valid[1:, :-1] & valid[1:, 1:] & valid[:-1, 1:]
    qr, qc = np.nonzero(quad)
    if qr.size == 0:
        raise TerrainError("a raster with at least one quad of 4 valid neighbouring samples",
                           f"{p}: none ({holes} of {valid.size} cells no-data)", "file")
    used = np.zeros_like(valid)
    used[:-1, :-1] |= quad
    used[1:, :-1] |= quad
    used[1:, 1:] |= quad
    used[:-1, 1:] |= quad
    flat_used = used.ravel()
    index = np.full(flat_used.size, -1, dtype=np.int64)
    nv = int(np.count_nonzero(flat_used))
    index[flat_used] = np.arange(nv, dtype=np.int64)
    x, z = georef.world_xz()
    rr, cc = np.nonzero(used)
    vertices = np.empty((nv, 3), dtype=np.float64)
    vertices[:, 0] = x[cc]
    vertices[:, 1] = elev[rr, cc] - origin[1]
    vertices[:, 2] = z[rr]
    del rr, cc
    a = qr * ncols + qc
    b = a + ncols
    c = b + 1
    d = a + 1
    tri = np.empty((2 * qr.size, 3), dtype=np.int64)
    tri[0::2, 0] = index[a]
    tri[0::2, 1] = index[b]
    tri[0::2, 2] = index[c]
    tri[1::2, 0] = index[a]
    tri[1::2, 1] = index[c]
    tri[1::2, 2] = index[d]
    names: list[str] = [material]
    mat = np.zeros(tri.shape[0], dtype=np.int64)
    if material_file is not None:
        mp = os.fspath(material_file)
        codes, cgeo, csha = _read(mp, "material_file")
        _same_grid(georef, cgeo, p, mp)
        sha = hashlib.sha256(f"{sha}:{csha}".encode("ascii")).hexdigest()
        names, table = _code_table(materials or {}, codes, material, mp)
        corner = np.empty(tri.shape[0], dtype=np.int64)
        corner[0::2] = b                  # T0's right angle: sample (r + 1, c)
        corner[1::2] = d                  # T1's right angle: sample (r, c + 1)
        code_of = codes.ravel()[corner]
        mat = _lookup(table, code_of)
    elif materials:
        raise TerrainError("no materials table without material_file (a raster of material codes)",
                           f"{len(materials)} code(s)", "materials")
    return TerrainSurface(name=name, kind="grid", vertices=vertices, triangles=tri, material=mat,
                          materials=tuple(names), radius=float(radius), source=p, sha256=sha,
                          georef=georef, elevation=elev, holes=holes)


def _replace(g: GridGeoref, **kw) -> GridGeoref:
    import dataclasses

    return dataclasses.replace(g, **kw)


def _same_grid(g: GridGeoref, h: GridGeoref, p: str, mp: str) -> None:
    diffs = []
    if (g.nrows, g.ncols) != (h.nrows, h.ncols):
        diffs.append(f"{h.nrows} x {h.ncols} cells against {g.nrows} x {g.ncols}")
    for what, a, b in (("cell size along x", g.dx, h.dx), ("cell size along y", g.dy, h.dy),
                       ("west edge", g.west, h.west), ("north edge", g.north, h.north)):
        tol = 1e-6 * min(g.dx, g.dy)
        if not abs(a - b) <= tol:
            diffs.append(f"{what} {b!r} against {a!r}")
    if diffs:
        raise TerrainError(f"a material raster on the grid of {p} (same rows, columns, cell size and corner)",
                           f"{mp}: " + "; ".join(diffs), "material_file")


def _code_table(materials: dict, codes: np.ndarray, default: str, mp: str):
    """(material names, {code: index}) for the codes of the material raster."""
    finite = codes[np.isfinite(codes)]
    if finite.size and not np.all(finite == np.round(finite)):
        bad = np.argwhere(np.isfinite(codes) & (codes != np.round(codes)))[0]
        raise TerrainError("integer material codes in every cell (or no-data)",
                           f"{mp}: {float(codes[bad[0], bad[1]])!r} at cell row {bad[0]}, col {bad[1]}", "material_file")
    present = np.unique(finite).astype(np.int64) if finite.size else np.zeros(0, np.int64)
    present_set = set(int(x) for x in present)
    names = [default]
    table: dict[int, int] = {}
    for k, m in materials.items():
        try:
            code = int(str(k).strip())
        except ValueError:
            raise TerrainError("integer material codes as keys (\"1\" = \"scree\")", f"'{k}'",
                               f"materials.{_quote(str(k))}") from None
        if code not in present_set:
            listed = ", ".join(str(x) for x in present[:20]) + (" ..." if present.size > 20 else "")
            raise TerrainError(f"a code that occurs in the material raster (codes found: {listed or 'none'})",
                               f"code {code}: in no cell of {mp}", f"materials.{_quote(str(k))}")
        if m not in names:
            names.append(m)
        table[code] = names.index(m)
    return names, table


def _quote(k: str) -> str:
    import json
    import re

    return k if re.match(r"^[A-Za-z0-9_-]+$", k) else json.dumps(k)


def _lookup(table: dict[int, int], code_of: np.ndarray) -> np.ndarray:
    out = np.zeros(code_of.shape, dtype=np.int64)
    if not table:
        return out
    ok = np.isfinite(code_of)
    c = np.where(ok, code_of, 0).astype(np.int64)
    keys = np.array(sorted(table), dtype=np.int64)
    vals = np.array([table[k] for k in sorted(table)], dtype=np.int64)
    pos = np.clip(np.searchsorted(keys, c), 0, keys.size - 1)
    hit = ok & (keys[pos] == c)
    out[hit] = vals[pos[hit]]
    return out
