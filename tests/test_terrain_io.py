"""Terrain input: mesh and raster readers, the raster writer, the scenario's terrain supports
(dembox.terrain, [[supports]] type = "mesh" / "grid", docs/scenario.md "Terrain supports").

Every file is made here, tiny, in tmp_path."""
from __future__ import annotations


import numpy as np
import pytest
import tomli_w
from click.testing import CliRunner

from dembox.cli import main
from dembox.scenario import ScenarioError, load_scenario, parse_scenario
from dembox.terrain import TerrainError, load_terrain, read_raster, write_raster

# --------------------------------------------------------------------------- builders
# An open, up-facing surface: 4 x 3 samples (x along columns, z along rows), heights on a
# grid of quarters (exact in float32, so the STL round trip is exact too).
NX, NZ = 4, 3


def gully():
    x, z = np.meshgrid(np.arange(NX, dtype=float), np.arange(NZ, dtype=float))
    y = 0.25 * x + 0.5 * (z == 1)
    v = np.c_[x.ravel(), y.ravel(), z.ravel()]
    f = []
    for r in range(NZ - 1):
        for c in range(NX - 1):
            a = r * NX + c
            f += [[a, a + NX, a + NX + 1], [a, a + NX + 1, a + 1]]     # CCW seen from +y
    return v, np.array(f, dtype=np.int64)


def write_obj(path, v, f, groups=None, extra=""):
    """groups: list of (face index where it starts, directive line)."""
    lines = ["# a test mesh"] + [f"v {float(a)!r} {float(b)!r} {float(c)!r}" for a, b, c in v]
    starts = dict(groups or [])
    for k, (a, b, c) in enumerate(f):
        if k in starts:
            lines.append(starts[k])
        lines.append(f"f {a + 1}/1 {b + 1}/1 {c + 1}/1")
    path.write_text("\n".join(lines) + "\n" + extra)
    return path


def write_mesh(path, v, f, fmt):
    import trimesh

    m = trimesh.Trimesh(vertices=v, faces=f, process=False)
    if fmt == "stl":
        path.write_bytes(trimesh.exchange.stl.export_stl(m))
    elif fmt == "stl_ascii":
        path.write_text(trimesh.exchange.stl.export_stl_ascii(m))
    elif fmt in ("ply", "ply_ascii"):
        path.write_bytes(trimesh.exchange.ply.export_ply(m, encoding="ascii" if fmt == "ply_ascii" else "binary"))
    else:
        write_obj(path, v, f)
    return path


def write_asc(path, values, west=100.0, south=200.0, cell=2.0, nodata=-9999.0, header=None):
    values = np.asarray(values, float)
    nrows, ncols = values.shape
    head = header or [f"ncols {ncols}", f"nrows {nrows}", f"xllcorner {west}", f"yllcorner {south}",
                      f"cellsize {cell}", f"NODATA_value {nodata}"]
    body = [" ".join(repr(float(x)) for x in row) for row in np.where(np.isnan(values), nodata, values)]
    path.write_text("\n".join(head + body) + "\n")
    return path


def write_tif(path, values, extratags):
    import tifffile

    tifffile.imwrite(path, np.asarray(values), metadata=None, extratags=extratags)
    return path


MESH_KW = dict(name="ground", material="rock", radius=0.01)


def doc(*supports, stages=None):
    d = {
        "format": 1,
        "simulation": {"dt": 1.0e-5, "duration": 0.1, "gravity": [0.0, -9.81, 0.0], "seed": 1},
        "output": {"file": "out.h5", "snapshot_every": 1.0e-3, "checkpoint_every": 0.05},
        "materials": {"brick": {"density": 1700.0}, "rock": {"density": 2600.0},
                      "scree": {"density": 2600.0}, "forest": {"density": 900.0}},
        "interactions": [{"pair": ["brick", m], "kn": 1e5, "en2": 0.5, "kt_kn": 0.4, "mu": 0.5}
                         for m in ("rock", "scree", "forest")],
        "shapes": {"brick": {"type": "box", "size": [0.031, 0.015, 0.008], "radius": 0.001}},
        "bodies": [{"shape": "brick", "material": "brick", "position": [1.0, 3.0, 1.0]}],
        "supports": list(supports),
    }
    if stages:
        d["stages"] = stages
        del d["simulation"]["duration"]
    return d


def save(tmp_path, d, name="s.toml"):
    p = tmp_path / name
    p.write_text(tomli_w.dumps(d))
    return p


def mesh_support(file="gully.obj", **kw):
    return {"name": "ground", "type": "mesh", "file": file, "material": "rock", "radius": 0.01, **kw}


def grid_support(file="valley.asc", **kw):
    return {"name": "valley", "type": "grid", "file": file, "material": "rock", "radius": 0.01, **kw}


def scenario_error(tmp_path, support) -> ScenarioError:
    with pytest.raises(ScenarioError) as e:
        load_scenario(save(tmp_path, doc(support)))
    return e.value


def quat_deg(ax, ay, az):
    from dembox.shapes import quat_from_euler_deg

    return np.asarray(quat_from_euler_deg(ax, ay, az))


def rotation(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


# --------------------------------------------------------------------------- meshes
@pytest.mark.parametrize("fmt,suffix", [("obj", "obj"), ("stl", "stl"), ("stl_ascii", "stl"),
                                        ("ply", "ply"), ("ply_ascii", "ply")])
def test_mesh_round_trip_with_placement(tmp_path, fmt, suffix):
    v, f = gully()
    path = write_mesh(tmp_path / f"gully.{suffix}", v, f, fmt)
    q = quat_deg(0.0, 30.0, 0.0)          # about y: still facing up
    s = load_terrain("mesh", path, **MESH_KW, scale=2.0, orientation=tuple(q), position=(1.0, 2.0, 3.0))
    expected = (2.0 * v) @ rotation(q).T + np.array([1.0, 2.0, 3.0])
    assert s.triangles.shape == f.shape and s.vertices.shape == v.shape      # STL: merged back to 12
    np.testing.assert_allclose(s.vertices[s.triangles], expected[f], rtol=0, atol=1e-12)
    assert (s.normals()[:, 1] > 0).all()
    assert s.kind == "mesh" and s.materials == ("rock",) and (s.material == 0).all()
    assert s.radius == 0.01 and s.georef is None and s.elevation is None
    import hashlib
    assert s.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()


def test_mesh_polygons_are_fanned_in_file_order(tmp_path):
    p = tmp_path / "quads.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 0 -1\nv 0 0 -1\nv 2 0 0\nv 2 0 -1\n"
                 "f 1 2 3 4\nf 2 5 6 3\n")
    s = load_terrain("mesh", p, **MESH_KW)
    assert s.triangles.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]]
    assert (s.normals()[:, 1] > 0).all()


def test_obj_relative_indices_vertex_colours_and_other_lines(tmp_path):
    p = tmp_path / "rel.obj"
    p.write_text("mtllib x.mtl\nv 0 0 0 1 0 0\nv 1 0 0 1 0 0\nvt 0 0\nv 1 0 -1 0.5 0.5 0.5\nvn 0 1 0\n"
                 "s off\nf -3//1 -2//1 -1//1   # a comment\nv 0 0 -1\nf 1 3 -1\n")
    s = load_terrain("mesh", p, **MESH_KW)
    assert s.triangles.tolist() == [[0, 1, 2], [0, 2, 3]]
    np.testing.assert_array_equal(s.vertices, [[0, 0, 0], [1, 0, 0], [1, 0, -1], [0, 0, -1]])


def test_an_open_mesh_facing_down_is_turned_up(tmp_path):
    v, f = gully()
    s = load_terrain("mesh", write_obj(tmp_path / "down.obj", v, f[:, ::-1]), **MESH_KW)
    assert (s.normals()[:, 1] > 0).all()
    assert [sorted(t) for t in s.triangles.tolist()] == [sorted(t) for t in f.tolist()]
    np.testing.assert_allclose(s.normals(), _normals(v, f))


def _normals(v, f):
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.linalg.norm(n, axis=1)[:, None]


def test_a_closed_mesh_is_wound_outward(tmp_path):
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    for faces in (box.faces, box.faces[:, ::-1]):               # outward and inward in the file
        s = load_terrain("mesh", write_mesh(tmp_path / "box.stl", box.vertices, faces, "stl"), **MESH_KW)
        a, b, c = (s.vertices[s.triangles[:, k]] for k in range(3))
        assert np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0 == pytest.approx(6.0)
        assert s.n_triangles == 12 and s.vertices.shape == (8, 3)


def test_obj_groups_map_to_materials(tmp_path):
    v, f = gully()
    # faces 0-3: group "slope" (usemtl granite); 4-7: group "scree_group"; 8-11: object "rest"
    groups = [(0, "g slope\nusemtl granite"), (4, "g scree_group\nusemtl"), (8, "o rest\ng")]
    path = write_obj(tmp_path / "g.obj", v, f, groups)
    s = load_terrain("mesh", path, **MESH_KW, materials={"scree_group": "scree", "granite": "forest"})
    assert s.materials == ("rock", "scree", "forest")
    assert s.material.tolist() == [2] * 4 + [1] * 4 + [0] * 4
    s = load_terrain("mesh", path, **MESH_KW, materials={"rest": "scree", "slope": "forest"})
    assert s.material.tolist() == [2] * 4 + [0] * 4 + [1] * 4
    with pytest.raises(TerrainError) as e:
        load_terrain("mesh", path, **MESH_KW, materials={"scree_grup": "scree"})
    assert e.value.key == "materials.scree_grup" and "did you mean 'scree_group'" in str(e.value)


# --------------------------------------------------------------------------- rasters
ELEV = np.array([[10.0, 11.0, 12.0, 13.0, 14.0],
                 [10.5, 11.5, np.nan, 13.5, 14.5],
                 [11.0, 12.0, 13.0, 14.0, 15.0],
                 [11.5, 12.5, 13.5, 14.5, 15.5]])


def test_raster_triangles_holes_elevations_and_world_frame(tmp_path):
    path = write_asc(tmp_path / "valley.asc", ELEV, west=100.0, south=200.0, cell=2.0)
    origin = (100.0, 5.0, 208.0)
    s = load_terrain("grid", path, **MESH_KW, origin=origin)
    valid = np.isfinite(ELEV)
    quads = valid[:-1, :-1] & valid[1:, :-1] & valid[1:, 1:] & valid[:-1, 1:]
    assert quads.sum() == 12 - 4 and s.n_triangles == 2 * quads.sum()
    assert s.holes == 1 and np.array_equal(np.isnan(s.elevation), ~valid)
    assert (s.normals()[:, 1] > 0).all() and (s.areas() > 0).all()
    g = s.georef
    assert (g.nrows, g.ncols, g.west, g.north, g.dx, g.dy, g.nodata) == (4, 5, 100.0, 208.0, 2.0, 2.0, -9999.0)
    assert g.origin == origin
    # every vertex is a sample: x = E - E0, y = Z - Z0, z = -(N - N0), E, N at cell centres
    col = (s.vertices[:, 0] + origin[0] - 100.0) / 2.0 - 0.5
    row = (208.0 - (origin[2] - s.vertices[:, 2])) / 2.0 - 0.5
    r, c = np.rint(row).astype(int), np.rint(col).astype(int)
    assert np.array_equal(row, r) and np.array_equal(col, c)
    assert np.array_equal(s.vertices[:, 1], ELEV[r, c] - origin[1])          # exact
    assert not ((r == 1) & (c == 2)).any()                                    # the hole is no vertex
    # the first quad: samples (0,0), (1,0), (1,1) then (0,0), (1,1), (0,1)
    rc = list(zip(r.tolist(), c.tolist()))
    assert [rc[i] for i in s.triangles[0]] == [(0, 0), (1, 0), (1, 1)]
    assert [rc[i] for i in s.triangles[1]] == [(0, 0), (1, 1), (0, 1)]


def test_asc_header_variants(tmp_path):
    v = ELEV[:2, :3].copy()
    v[1, 2] = 11.75
    head = ["NCOLS 3", "NROWS 2", "XLLCENTER 101.0", "YLLCENTER 201.5", "DX 2.0", "DY 3.0"]
    vals, g = read_raster(write_asc(tmp_path / "c.asc", v, header=head))
    assert (g.west, g.north, g.dx, g.dy, g.nodata) == (100.0, 206.0, 2.0, 3.0, None)
    assert np.array_equal(vals, v)


def geotiff_tags(pixel_scale=(2.0, 2.0, 0.0), tie=(0, 0, 0, 100.0, 208.0, 0), raster_type=1,
                 nodata="-9999", epsg=32632, transform=None):
    keys = (1, 1, 0, 3, 1024, 0, 1, 1, 1025, 0, 1, raster_type, 3072, 0, 1, epsg)
    tags = [(34735, "H", len(keys), keys, True), (34737, "s", 0, "WGS 84 / UTM zone 32N|", True)]
    if transform is not None:
        tags.append((34264, "d", 16, tuple(transform), True))
    else:
        tags += [(33550, "d", 3, pixel_scale, True), (33922, "d", 6, tie, True)]
    if nodata is not None:
        tags.append((42113, "s", 0, nodata, True))
    return tags


def test_geotiff_georeference(tmp_path):
    data = np.where(np.isnan(ELEV), -9999.0, ELEV).astype(np.float32)
    vals, g = read_raster(write_tif(tmp_path / "a.tif", data, geotiff_tags()))
    assert (g.nrows, g.ncols, g.west, g.north, g.dx, g.dy, g.nodata, g.fmt) == \
        (4, 5, 100.0, 208.0, 2.0, 2.0, -9999.0, "tif")
    assert np.array_equal(np.isnan(vals), np.isnan(ELEV)) and np.array_equal(vals[1, 1], 11.5)
    assert g.geotiff_tags[34735][-1] == 32632 and "UTM" in g.geotiff_tags[34737]
    # a tie point that is not at pixel (0, 0); PixelIsPoint: the tie point is a pixel centre
    _, g = read_raster(write_tif(tmp_path / "b.tif", data, geotiff_tags(tie=(1, 2, 0, 103.0, 203.0, 0),
                                                                         raster_type=2)))
    assert (g.west, g.north) == (103.0 - 1 * 2.0 - 1.0, 203.0 + 2 * 2.0 + 1.0) == (100.0, 208.0)
    # ModelTransformationTag without rotation
    m = (2.0, 0, 0, 100.0, 0, -2.0, 0, 208.0, 0, 0, 0, 0, 0, 0, 0, 1)
    _, g = read_raster(write_tif(tmp_path / "c.tif", data, geotiff_tags(transform=m)))
    assert (g.west, g.north, g.dx, g.dy) == (100.0, 208.0, 2.0, 2.0)
    s = load_terrain("grid", tmp_path / "c.tif", **MESH_KW)
    assert s.n_triangles == 16 and s.holes == 1


def test_geotiff_refusals(tmp_path):
    data = ELEV.astype(np.float32)
    m = (2.0, 0.5, 0, 100.0, 0.5, -2.0, 0, 208.0, 0, 0, 0, 0, 0, 0, 0, 1)
    with pytest.raises(TerrainError, match="rotated raster"):
        read_raster(write_tif(tmp_path / "rot.tif", data, geotiff_tags(transform=m)))
    with pytest.raises(TerrainError, match="none of these tags"):
        read_raster(write_tif(tmp_path / "plain.tif", data, []))
    with pytest.raises(TerrainError, match="cell size 0.0"):
        read_raster(write_tif(tmp_path / "zero.tif", data, geotiff_tags(pixel_scale=(2.0, 0.0, 0.0))))


@pytest.mark.parametrize("suffix", ["asc", "tif"])
@pytest.mark.parametrize("source", ["asc", "tif"])
def test_write_read_round_trip(tmp_path, suffix, source):
    if source == "asc":
        (tmp_path / "in.prj").write_text("PROJCS[\"test\"]")
        _, g = read_raster(write_asc(tmp_path / "in.asc", ELEV, west=100.5, south=200.25, cell=0.5))
    else:
        _, g = read_raster(write_tif(tmp_path / "in.tif", ELEV.astype(np.float32),
                                     geotiff_tags(raster_type=2)))
    values = np.random.default_rng(3).normal(size=(g.nrows, g.ncols))
    values[0, 1] = np.nan
    out = write_raster(tmp_path / f"out.{suffix}", values, g)
    back, h = read_raster(out)
    assert np.array_equal(np.isnan(back), np.isnan(values))
    assert np.array_equal(back[~np.isnan(values)], values[~np.isnan(values)])
    assert (h.nrows, h.ncols, h.west, h.north, h.dx, h.dy, h.nodata) == \
        (g.nrows, g.ncols, g.west, g.north, g.dx, g.dy, -9999.0)
    if suffix == "tif":
        if source == "tif":
            assert h.geotiff_tags == g.geotiff_tags            # the CRS travels
        else:
            assert h.geotiff_tags[34735][3] >= 1 and 3072 not in h.geotiff_tags[34735][4::4]
    elif source == "asc":
        assert h.prj == "PROJCS[\"test\"]"
    with pytest.raises(ValueError, match="shape"):
        write_raster(tmp_path / "bad.asc", values[:, 1:], g)


def test_material_raster(tmp_path):
    write_asc(tmp_path / "valley.asc", ELEV)
    codes = np.array([[1, 1, 2, 2, 2],
                      [1, 3, 2, 2, 2],
                      [1, 1, np.nan, 2, 2],
                      [1, 1, 2, 2, 2]])
    write_asc(tmp_path / "cover.asc", codes)
    s = load_terrain("grid", tmp_path / "valley.asc", **MESH_KW, material_file=tmp_path / "cover.asc",
                     materials={"1": "scree", "2": "forest"})
    assert s.materials == ("rock", "scree", "forest")
    # each triangle: the code of the cell of its right-angle corner (r+1, c) / (r, c+1)
    valid = np.isfinite(ELEV)
    quads = np.argwhere(valid[:-1, :-1] & valid[1:, :-1] & valid[1:, 1:] & valid[:-1, 1:])
    corner = []
    for r, c in quads:
        corner += [codes[r + 1, c], codes[r, c + 1]]
    want = [{1.0: 1, 2.0: 2}.get(x, 0) if np.isfinite(x) else 0 for x in corner]
    assert s.material.tolist() == want
    assert 0 in want and 1 in want and 2 in want


def test_terrain_support_in_a_scenario(tmp_path):
    v, f = gully()
    write_obj(tmp_path / "gully.obj", v, f, [(0, "g top"), (6, "g bottom")])
    write_asc(tmp_path / "valley.asc", ELEV)
    write_asc(tmp_path / "cover.asc", np.where(np.isnan(ELEV), 1, 2))
    d = doc(mesh_support(materials={"top": "scree"}, scale=0.5, position=[0.0, 1.0, 0.0],
                         orientation_deg=[0.0, 90.0, 0.0]),
            grid_support(origin=[100.0, 0.0, 208.0], material_file="cover.asc", materials={"2": "forest"}),
            stages=[{"name": "settle", "duration": 0.01, "remove": ["ground"]},
                    {"name": "run", "duration": 0.01, "remove": ["valley"]}])
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "s.toml").write_text(tomli_w.dumps(d).replace('"gully.obj"', '"../gully.obj"')
                                .replace('"valley.asc"', '"../valley.asc"').replace('"cover.asc"', '"../cover.asc"'))
    sc = load_scenario(sub / "s.toml")
    ground, valley = sc.supports
    assert ground.is_terrain and ground.path == str(tmp_path / "gully.obj") and ground.file == "../gully.obj"
    assert ground.surface.materials == ("rock", "scree") and ground.surface.material.tolist() == [1] * 6 + [0] * 6
    assert ground.scale == 0.5 and ground.position == (0.0, 1.0, 0.0)
    assert valley.map_origin == (100.0, 0.0, 208.0) and valley.material_map() == {"2": "forest"}
    assert valley.surface.materials == ("rock", "forest") and valley.all_materials() == ("rock", "forest")
    assert sc.terrain_supports == (ground, valley) and sc.files_loaded
    assert sc.stages[0].remove == ("ground",) and sc.stages[1].remove == ("valley",)
    assert ("brick", "forest") in sc.used_pairs() and ("brick", "scree") in sc.used_pairs()
    # the stored scenario, read again without its files
    again = parse_scenario(sc.text, source=str(sub / "s.toml"), load_files=False)
    assert again.supports[0].surface is None and not again.files_loaded
    assert again.supports == sc.supports                                   # surface not compared
    assert again.canonical_hash != sc.canonical_hash
    digests = {s.name: s.surface.sha256 for s in sc.supports}
    assert parse_scenario(sc.text, source="<stored>", load_files=False,
                          terrain_sha256=digests).canonical_hash == sc.canonical_hash
    # check prints the terrain (the model may or may not build terrain supports yet)
    r = CliRunner().invoke(main, ["check", str(sub / "s.toml")])
    from dembox.terrain.report import terrain_report
    for line in terrain_report(sc):
        assert line in r.output.splitlines()
    assert "terrain supports[1] 'valley': grid ../valley.asc -> 16 triangles" in r.output
    assert "warning: 1 no-data cell (holes: no support there) within rows 1-1, cols 2-2" in r.output
    assert "materials (share of the area): rock 50.0 %, scree 50.0 %" in r.output


def test_canonical_hash_follows_the_terrain_files(tmp_path):
    write_asc(tmp_path / "valley.asc", ELEV)
    write_asc(tmp_path / "cover.asc", np.ones_like(ELEV))
    p = save(tmp_path, doc(grid_support(material_file="cover.asc")))
    h0 = load_scenario(p).canonical_hash
    assert load_scenario(p).canonical_hash == h0
    write_asc(tmp_path / "valley.asc", ELEV + 0.5)
    h1 = load_scenario(p).canonical_hash
    write_asc(tmp_path / "cover.asc", 2 * np.ones_like(ELEV))
    h2 = load_scenario(p).canonical_hash
    assert len({h0, h1, h2}) == 3


def test_used_pairs_name_the_terrain_support(tmp_path):
    write_asc(tmp_path / "valley.asc", ELEV)
    write_asc(tmp_path / "cover.asc", np.ones_like(ELEV))
    d = doc(grid_support(material_file="cover.asc", materials={"1": "scree"}))
    d["interactions"] = [it for it in d["interactions"] if it["pair"][1] != "scree"]
    with pytest.raises(ScenarioError) as e:
        load_scenario(save(tmp_path, d))
    assert e.value.key == "interactions"
    assert "terrain supports[0] 'valley'" in str(e.value) and '["brick", "scree"]' in str(e.value)


def test_a_block_touches_a_terrain_whole_or_not_at_all(tmp_path):
    """collide = false with one of a terrain's materials and not its other: refused."""
    write_asc(tmp_path / "valley.asc", ELEV)
    write_asc(tmp_path / "cover.asc", np.ones_like(ELEV))
    d = doc(grid_support(material_file="cover.asc", materials={"1": "scree"}))
    k = next(n for n, it in enumerate(d["interactions"]) if it["pair"][1] == "scree")
    d["interactions"][k] = {"pair": d["interactions"][k]["pair"], "collide": False}
    with pytest.raises(ScenarioError) as e:
        load_scenario(save(tmp_path, d))
    assert e.value.key == f"interactions[{k}].collide"
    assert "whole or not at all" in str(e.value) and "terrain supports[0] 'valley'" in str(e.value)
    for it in d["interactions"]:            # with neither material, the terrain is passed through
        if it.get("pair", [None])[0] == "brick" and "collide" not in it and it["pair"][1] != "brick":
            for key in ("kn", "en2", "kt_kn", "mu"):
                it.pop(key)
            it["collide"] = False
    load_scenario(save(tmp_path, d))


# --------------------------------------------------------------------------- bad input
def _bad_obj(tmp_path, text):
    (tmp_path / "gully.obj").write_text(text)
    return scenario_error(tmp_path, mesh_support())


SQUARE = "v 0 0 0\nv 1 0 0\nv 1 0 -1\nv 0 0 -1\n"


@pytest.mark.parametrize("text,where,what", [
    (SQUARE.replace("v 1 0 0", "v 1 x 0") + "f 1 2 3\n", "line 2", "numbers in 'v x y z'"),
    (SQUARE.replace("v 1 0 0", "v 1 nan 0") + "f 1 2 3\n", "vertex 1 (line 2)", "finite vertex"),
    (SQUARE.replace("v 1 0 0", "v 1 inf 0") + "f 1 2 3\n", "vertex 1 (line 2)", "finite vertex"),
    (SQUARE + "f 1 2 3\nf 1 2 9\n", "face 1 (line 6)", "vertex indices from 1 to 4"),
    (SQUARE + "f 1 2 3\nf 1 2 2\n", "face 1 (line 6)", "non-zero area"),
    (SQUARE + "v 2 0 0\nf 1 2 3\nf 1 2 5\n", "face 1 (line 7)", "non-zero area"),
    (SQUARE + "f 1 2 3\nf 1 4 3\n", "face 1 (line 6): wound against its neighbour face 0 (line 5)",
     "consistently wound"),
    (SQUARE + "v 0.5 1 -0.5\nf 1 2 3\nf 1 3 4\nf 1 5 3\n", "shared by 3 faces: face 0 (line 6), face 1 (line 7), "
     "face 2 (line 8)", "manifold"),
    (SQUARE, "no 'f' line (4 vertices)", "at least one face"),
])
def test_bad_obj(tmp_path, text, where, what):
    e = _bad_obj(tmp_path, text)
    assert e.key == "supports[0].file"
    assert str(tmp_path / "gully.obj") in e.found and where in e.found, e.found
    assert what in e.expected


def test_bad_stl_names_the_facet_and_line(tmp_path):
    v, f = gully()
    v[5, 1] = np.nan
    write_mesh(tmp_path / "g.stl", v, f, "stl_ascii")
    e = scenario_error(tmp_path, mesh_support("g.stl"))
    assert e.key == "supports[0].file" and "facet 0 vertex 2 (line " in e.found and "nan" in e.found
    (tmp_path / "g.stl").write_bytes(b"\x00" * 84 + b"\x01")
    e = scenario_error(tmp_path, mesh_support("g.stl"))
    assert e.key == "supports[0].file" and "STL" in e.expected and "g.stl" in e.found
    # binary, with a degenerate facet
    v, f = gully()
    f[4] = [f[4][0], f[4][0], f[4][1]]
    write_mesh(tmp_path / "d.stl", v, f, "stl")
    e = scenario_error(tmp_path, mesh_support("d.stl"))
    assert "facet 4: a degenerate triangle" in e.found


def test_missing_file_and_unknown_suffix(tmp_path):
    e = scenario_error(tmp_path, mesh_support("nope.obj"))
    assert e.key == "supports[0].file" and "nope.obj: no such file" in e.found
    (tmp_path / "valley.asc").write_text("")
    e = scenario_error(tmp_path, mesh_support("valley.asc"))
    assert e.key == "supports[0].file" and ".obj, .stl, .ply" in e.expected and 'type = "grid"' in e.expected
    e = scenario_error(tmp_path, grid_support("valley.dem"))
    assert e.key == "supports[0].file" and ".asc, .tif, .tiff" in e.expected and "valley.dem" in e.found


@pytest.mark.parametrize("change,where,what", [
    (lambda h, b: (h[:4] + ["cellsize 0"] + h[5:], b), "line 5: cellsize 0.0", "positive cell size"),
    (lambda h, b: (h[:4] + ["cellsize -2"] + h[5:], b), "line 5: cellsize -2.0", "positive cell size"),
    (lambda h, b: (h, b[:-1] + [b[-1].rsplit(" ", 1)[0]]), "11 values from line 7", "3 x 4 = 12 values"),
    (lambda h, b: (h, [b[0], b[1].replace("5.0", "x"), b[2]]), "line 8: 'x' at cell row 1, col 1", "a number"),
    (lambda h, b: (h, [b[0], b[1], b[2].replace("9.0", "inf")]), "line 9: inf at cell row 2, col 1", "finite"),
    (lambda h, b: (h, [" ".join(["-9999"] * 4)] * 3), "every one of its 12 cells is no-data", "valid cells"),
    (lambda h, b: (h[:2] + h[3:], b), "neither before the values (line 6)", "'xllcorner' (or 'xllcenter')"),
    (lambda h, b: (h + ["bogus 1"], b), "line 7: 'bogus'", "header key"),
])
def test_bad_asc(tmp_path, change, where, what):
    head = ["ncols 4", "nrows 3", "xllcorner 0", "yllcorner 0", "cellsize 1", "NODATA_value -9999"]
    body = [" ".join(repr(float(4 * r + c)) for c in range(4)) for r in range(3)]
    h, b = change(head, body)
    (tmp_path / "valley.asc").write_text("\n".join(h + b) + "\n")
    e = scenario_error(tmp_path, grid_support())
    assert e.key == "supports[0].file"
    assert str(tmp_path / "valley.asc") in e.found and where in e.found, e.found
    assert what in e.expected, e.expected


def test_bad_material_raster(tmp_path):
    write_asc(tmp_path / "valley.asc", ELEV)
    write_asc(tmp_path / "cover.asc", np.ones((4, 6)))
    e = scenario_error(tmp_path, grid_support(material_file="cover.asc", materials={"1": "scree"}))
    assert e.key == "supports[0].material_file" and "4 x 6 cells against 4 x 5" in e.found
    write_asc(tmp_path / "cover.asc", np.ones_like(ELEV), west=101.0)
    e = scenario_error(tmp_path, grid_support(material_file="cover.asc"))
    assert e.key == "supports[0].material_file" and "west edge 101.0 against 100.0" in e.found
    write_asc(tmp_path / "cover.asc", np.ones_like(ELEV))
    e = scenario_error(tmp_path, grid_support(material_file="cover.asc", materials={"7": "scree"}))
    assert e.key == "supports[0].materials.7" and "code 7: in no cell of" in e.found and "cover.asc" in e.found
    assert "codes found: 1" in e.expected
    e = scenario_error(tmp_path, grid_support(material_file="cover.asc", materials={"a": "scree"}))
    assert e.key == "supports[0].materials.a" and "integer material code" in e.expected
    e = scenario_error(tmp_path, grid_support(material_file="cover.asc", materials={"1": "sand"}))
    assert e.key == "supports[0].materials.1" and "did you mean 'scree'" not in e.expected
    assert "the name of a defined material" in e.expected
    e = scenario_error(tmp_path, grid_support(materials={"1": "scree"}))
    assert e.key == "supports[0].material_file"
    e = scenario_error(tmp_path, grid_support(material_file="nothere.asc"))
    assert e.key == "supports[0].material_file" and "nothere.asc: no such file" in e.found


def test_key_checks(tmp_path):
    write_asc(tmp_path / "valley.asc", ELEV)
    e = scenario_error(tmp_path, grid_support(materail_file="cover.asc"))
    assert e.key == "supports[0].materail_file" and "did you mean 'material_file'" in e.expected
    e = scenario_error(tmp_path, grid_support(scale=2.0))                  # a mesh key
    assert e.key == "supports[0].scale"
    e = scenario_error(tmp_path, {**grid_support(), "type": "grd"})
    assert e.key == "supports[0].type" and "did you mean 'grid'" in e.expected
    e = scenario_error(tmp_path, mesh_support(scale=0.0))
    assert e.key == "supports[0].scale"
    e = scenario_error(tmp_path, {k: v for k, v in mesh_support().items() if k != "file"})
    assert e.key == "supports[0].file" and "nothing" in e.found
    e = scenario_error(tmp_path, mesh_support(orientation=[1.0, 0.1, 0.0, 0.0]))
    assert e.key == "supports[0].orientation"


def test_cli_exits_2_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "gully.obj").write_text(SQUARE + "f 1 2 3\nf 1 2 2\n")
    p = save(tmp_path, doc(mesh_support()))
    for args in (["check", str(p)], ["run", str(p), "-o", str(tmp_path / "run.h5")], ["run", str(p)]):
        r = CliRunner().invoke(main, args)
        assert r.exit_code == 2, r.output
        assert "supports[0].file: expected triangles of non-zero area" in r.output
        assert "face 1 (line 6)" in r.output
    assert not (tmp_path / "run.h5").exists() and not (tmp_path / "out.h5").exists()
