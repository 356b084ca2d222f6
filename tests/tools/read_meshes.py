#!/usr/bin/env python3
"""Independent read-back of myomesh's mesh exports (issue 10): meshio, the `vtk` package,
the `gmsh` package and the stdlib.

usage: read_meshes.py FIBERS.bin SX,SY,SZ [--part NAME=PART.bin ...] FILE...

FIBERS.bin is read here with `struct` (reference §1.1, both header variants). Each FILE is
checked by its name:
  *.vts           stdlib XML: dimensions nx×ny×points and every point equal to the fiber points
  fibers*.vtu     meshio: nx·ny·points points equal to the fiber points, linear hexahedra
  lin*.{vtu,msh,inp}   meshio: the mesh sampled with strides SX,SY,SZ (reference §1.6, serial),
  quad*.{vtu,msh,inp}  linear or quadratic (27 nodes; .inp: 20), points equal to the sampled
                  fiber points in x-fastest order; cell counts; node ordering checked against
                  VTK's definitions (edge/face/centre nodes at the index midpoints of their
                  corners); positive Jacobian determinant at the centre and corner 0 of every
                  cell; fiber_direction (vtu, msh) of unit length along +z; the muscle group.
  parts_*.{vtu,msh,inp,xdmf}  as lin*/quad* (by "quad" in the name), followed by every --part
                  sampled with the same strides, one group per part (muscle first).
  *.xdmf          meshio (run in the file's folder: it resolves Binary paths against the
                  working directory) and vtk's vtkXdmfReader.
Second readers: every .vts/.vtu/.vtp is also read by the `vtk` package (its XML readers;
point counts, coordinates, cells, and for .vtu the node order and Jacobians from vtk's
connectivity plus vtkMeshQuality's hex Jacobian for linear cells); every .msh also by `gmsh`
(nodes, elements, physical groups, the fiber_direction view, and Gmsh's own Jacobian
determinants at the element centre and corners). vtk is required; without gmsh the MSH
check by gmsh is skipped with a message on stderr ("SKIP gmsh: ...").
Prints one JSON line per file; exits non-zero with a message on the first failure.
"""
import json, math, struct, sys
import xml.etree.ElementTree as ET

try:
    import meshio
    import numpy as np
except ImportError as e:  # the test must fail loudly, not skip
    sys.exit(f"meshio/numpy missing ({e}): pip install meshio")
try:
    import vtk
    from vtk.util.numpy_support import vtk_to_numpy
except (ImportError, OSError) as e:  # OSError: a shared library of the wheel is missing
    sys.exit(f"the vtk package is missing ({e}): pip install vtk (deploy/install-deps.sh)")
try:
    import gmsh
except (ImportError, OSError) as e:  # tolerated: gmsh's wheel does not install everywhere
    gmsh = None
    print(f"SKIP gmsh: the gmsh package is missing ({e}); MSH files are read by meshio only",
          file=sys.stderr)


def read_bin(path):
    d = open(path, "rb").read()
    text = d[:32]
    hl = struct.unpack("<i", d[32:36])[0]
    ints = struct.unpack("<9i", d[36:72])
    nf, npts = ints[0], ints[1]
    if b"version 2" in text:
        nx, ny = ints[2], ints[3]
    else:
        nx = ny = int(round(math.sqrt(nf)))
    pts = np.frombuffer(d[32 + hl:], dtype="<f8").reshape(ny, nx, npts, 3)
    return nx, ny, npts, pts


def stride_indices(n, s):
    # Reference §1.6, one subdomain: every s-th index, the last, second-to-last at the midpoint.
    count = math.ceil((n - 1) / s) + 1
    idx = [i * s for i in range(count - 1)] + [n - 1]
    if count >= 3:
        i = count - 2
        idx[i] = int(0.5 * ((i - 1) * s + n - 1))
    return idx


def quad_indices(n, s):
    count = (n - 1) // (2 * s) * 2 + 1
    idx = [i * s for i in range(count)]
    idx[-1] = n - 1
    if count >= 3:
        i = count - 2
        idx[i] = int(0.5 * ((i - 1) * s + n - 1))
    return idx


def expected_nodes(pts, ix, iy, iz):
    return np.array([pts[j, i, k] for k in iz for j in iy for i in ix])


EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
FACES = [(0, 3, 7, 4), (1, 2, 6, 5), (0, 1, 5, 4), (3, 2, 6, 7), (0, 1, 2, 3), (4, 5, 6, 7)]


def fail(msg):
    sys.exit(msg)


def check_cells(name, points, cells, dims):
    """cells: (n, 8|20|27) in VTK order; dims: node grid (x fastest)."""
    nx, ny, nz = dims
    ijk = np.stack([np.arange(len(points)) % nx, (np.arange(len(points)) // nx) % ny,
                    np.arange(len(points)) // (nx * ny)], axis=1)
    c = ijk[cells]  # (n, nodes, 3) integer grid positions
    k = cells.shape[1]
    if k > 8:
        for e, (a, b) in enumerate(EDGES):
            if not np.array_equal(2 * c[:, 8 + e], c[:, a] + c[:, b]):
                fail(f"{name}: edge node {8 + e} is not between corners {a} and {b}")
    if k == 27:
        for f, face in enumerate(FACES):
            if not np.array_equal(4 * c[:, 20 + f], sum(c[:, v] for v in face)):
                fail(f"{name}: face node {20 + f} is not the centre of corners {face}")
        if not np.array_equal(8 * c[:, 26], c[:, :8].sum(axis=1)):
            fail(f"{name}: node 26 is not the cell centre")
    p = points[cells[:, :8]]
    da = (p[:, 1] - p[:, 0] + p[:, 2] - p[:, 3] + p[:, 5] - p[:, 4] + p[:, 6] - p[:, 7]) / 4
    db = (p[:, 3] - p[:, 0] + p[:, 2] - p[:, 1] + p[:, 7] - p[:, 4] + p[:, 6] - p[:, 5]) / 4
    dc = (p[:, 4] - p[:, 0] + p[:, 5] - p[:, 1] + p[:, 6] - p[:, 2] + p[:, 7] - p[:, 3]) / 4
    det = np.einsum("ij,ij->i", np.cross(da, db), dc)
    det0 = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 3] - p[:, 0]), p[:, 4] - p[:, 0])
    if not (det > 0).all() or not (det0 > 0).all():
        fail(f"{name}: {(det <= 0).sum()} cells with a non-positive Jacobian at the centre, "
             f"{(det0 <= 0).sum()} at corner 0")
    return float(det.min())


def grid_points(pts):
    ny, nx, npts = pts.shape[:3]
    return pts.transpose(2, 0, 1, 3).reshape(-1, 3)  # x fastest, then y, then k


def structured_dets(p, dims):
    """Centre Jacobian determinants of the cells of a structured grid (x fastest)."""
    nx, ny, nz = dims
    g = p.reshape(nz, ny, nx, 3)
    def d(axis):
        a = np.diff(g, axis=axis)
        for ax in (0, 1, 2):
            if ax != axis:
                a = 0.5 * (a.take(range(a.shape[ax] - 1), axis=ax) + a.take(range(1, a.shape[ax]), axis=ax))
        return a.reshape(-1, 3)
    dx, dy, dz = d(2), d(1), d(0)
    return np.einsum("ij,ij->i", np.cross(dx, dy), dz)


def check_vts(path, nx, ny, npts, pts):
    root = ET.parse(path).getroot()
    grid = root.find("StructuredGrid")
    ext = list(map(int, grid.get("WholeExtent").split()))
    if ext != [0, nx - 1, 0, ny - 1, 0, npts - 1]:
        fail(f"{path}: extent {ext}")
    arr = root.find(".//Points/DataArray")
    v = np.array(arr.text.split(), dtype=float).reshape(-1, 3)
    want = grid_points(pts)
    if v.shape != want.shape or not np.array_equal(v, want):
        fail(f"{path}: points differ from the fiber file (stdlib XML)")
    r = vtk.vtkXMLStructuredGridReader()
    r.SetFileName(path)
    r.Update()
    o = r.GetOutput()
    dims = [0, 0, 0]
    o.GetDimensions(dims)
    if dims != [nx, ny, npts]:
        fail(f"{path}: vtk reads dimensions {dims}")
    vp = vtk_to_numpy(o.GetPoints().GetData())
    if not np.array_equal(vp, want):
        fail(f"{path}: vtk reads other points")
    det = structured_dets(vp, (nx, ny, npts))
    if not ((det > 0).all() or (det < 0).all()):
        fail(f"{path}: cells of both orientations ({(det > 0).sum()} positive, {(det < 0).sum()} negative)")
    return {"file": path, "points": len(v), "cells": o.GetNumberOfCells(), "reader": "stdlib+vtk",
            "handedness": "right" if det[0] > 0 else "left"}


def check_vtp(path, nx, ny, npts, pts):
    r = vtk.vtkXMLPolyDataReader()
    r.SetFileName(path)
    r.Update()
    o = r.GetOutput()
    fibers = pts.reshape(nx * ny, npts, 3)
    valid = [f for f in range(nx * ny) if (fibers[f] == 0).all(axis=1).sum() < 2]
    if o.GetNumberOfLines() != len(valid) or o.GetNumberOfPoints() != len(valid) * npts:
        fail(f"{path}: {o.GetNumberOfLines()} lines / {o.GetNumberOfPoints()} points, "
             f"want {len(valid)} / {len(valid) * npts}")
    vp = vtk_to_numpy(o.GetPoints().GetData())
    lines = o.GetLines()
    offsets = vtk_to_numpy(lines.GetOffsetsArray())
    conn = vtk_to_numpy(lines.GetConnectivityArray())
    for n, f in enumerate(valid):
        ids = conn[offsets[n]:offsets[n + 1]]
        if not np.array_equal(vp[ids], fibers[f]):
            fail(f"{path}: line {n} is not fiber {f}")
    return {"file": path, "points": len(vp), "lines": len(valid), "reader": "vtk"}


def vtk_unstructured(o, path):
    pts = vtk_to_numpy(o.GetPoints().GetData())
    offsets = vtk_to_numpy(o.GetCells().GetOffsetsArray())
    conn = vtk_to_numpy(o.GetCells().GetConnectivityArray())
    try:  # VTK >= 9.6: GetCellTypes() is the array; older: GetCellTypesArray()
        types = vtk_to_numpy(o.GetCellTypes())
    except TypeError:
        types = vtk_to_numpy(o.GetCellTypesArray())
    sizes = set(np.diff(offsets).tolist())
    if len(sizes) != 1:
        fail(f"{path}: vtk reads cells of sizes {sizes}")
    return pts, conn.reshape(len(offsets) - 1, sizes.pop()), types


def vtk_hex_jacobian(o):
    q = vtk.vtkMeshQuality()
    q.SetInputData(o)
    q.SetHexQualityMeasureToJacobian()
    q.Update()
    return vtk_to_numpy(q.GetOutput().GetCellData().GetArray("Quality"))


class Expected:
    """The points and node grids a sampled file must hold: the muscle, then the parts."""

    def __init__(self, bins, strides, quad):
        f = quad_indices if quad else stride_indices
        self.parts, pts_all = [], []
        for name, bin_path in bins:
            nx, ny, npts, pts = read_bin(bin_path)
            ix, iy, iz = f(nx, strides[0]), f(ny, strides[1]), f(npts, strides[2])
            pts_all.append(expected_nodes(pts, ix, iy, iz))
            span = 2 if quad else 1
            dims = (len(ix), len(iy), len(iz))
            cells = ((dims[0] - 1) // span) * ((dims[1] - 1) // span) * ((dims[2] - 1) // span)
            self.parts.append((name, dims, cells))
        self.points = np.concatenate(pts_all)

    def ncells(self):
        return sum(c for _, _, c in self.parts)


def check_sampled(path, m_points, cells, exp):
    """Cells (VTK order) part by part: node order on each part's grid, positive Jacobians."""
    first_node, first_cell, dets = 0, 0, []
    for name, dims, ncell in exp.parts:
        block = cells[first_cell:first_cell + ncell]
        nnodes = dims[0] * dims[1] * dims[2]
        if ((block < first_node) | (block >= first_node + nnodes)).any():
            fail(f"{path}: cells of part {name} use nodes of another part")
        dets.append(check_cells(f"{path} [{name}]", m_points[first_node:first_node + nnodes],
                                block - first_node, dims))
        first_node += nnodes
        first_cell += ncell
    return min(dets)


def check_gmsh(path, exp, cell_type):
    if gmsh is None:
        return None
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.open(path)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        order = np.argsort(tags)
        xyz = coords.reshape(-1, 3)[order]
        if len(tags) != len(exp.points) or not np.allclose(xyz, exp.points, rtol=0, atol=1e-12):
            fail(f"{path}: gmsh reads {len(tags)} nodes, not the {len(exp.points)} sampled points")
        ty = {"hexahedron": 5, "hexahedron27": 12}[cell_type]
        etags, _ = gmsh.model.mesh.getElementsByType(ty)
        if len(etags) != exp.ncells():
            fail(f"{path}: gmsh reads {len(etags)} elements of type {ty}, want {exp.ncells()}")
        # Gmsh's own Jacobians at the centre and the 8 corners of the reference cube [-1, 1]^3.
        local = [0.0, 0.0, 0.0] + [c for z in (-1, 1) for y in (-1, 1) for x in (-1, 1) for c in (x, y, z)]
        _, det, _ = gmsh.model.mesh.getJacobians(ty, local)
        det = np.asarray(det).reshape(len(etags), 9)
        if not (det > 0).all():
            fail(f"{path}: gmsh computes {(det <= 0).any(axis=1).sum()} elements with a non-positive Jacobian")
        names = {gmsh.model.getPhysicalName(d, t) for d, t in gmsh.model.getPhysicalGroups(3)}
        want = {name for name, _, _ in exp.parts}
        if names != want:
            fail(f"{path}: gmsh reads physical groups {names}, want {want}")
        views = [gmsh.option.getString(f"View[{i}].Name") for i in range(len(gmsh.view.getTags()))]
        if "fiber_direction" not in views:
            fail(f"{path}: gmsh reads views {views}, no fiber_direction")
        return float(det.min())
    finally:
        gmsh.finalize()


def check_vtk_vtu(path, exp, quad):
    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(path)
    r.Update()
    o = r.GetOutput()
    pts, conn, types = vtk_unstructured(o, path)
    want_type = 29 if quad else 12
    if not (types == want_type).all() or len(conn) != exp.ncells():
        fail(f"{path}: vtk reads {len(conn)} cells of types {set(types.tolist())}")
    if not np.allclose(pts, exp.points, rtol=0, atol=1e-12):
        fail(f"{path}: vtk reads other points")
    det = check_sampled(path + " (vtk)", pts, conn, exp)
    if not quad:
        jac = vtk_hex_jacobian(o)
        if not (jac > 0).all():
            fail(f"{path}: vtkMeshQuality finds {(jac <= 0).sum()} hexahedra with a non-positive Jacobian")
    return det


def check_vtk_xdmf(path, exp, quad):
    r = vtk.vtkXdmfReader()
    r.SetFileName(path)
    r.Update()
    o = r.GetOutputDataObject(0)
    if o is None or o.GetNumberOfPoints() != len(exp.points):
        fail(f"{path}: vtkXdmfReader reads {o and o.GetNumberOfPoints()} points, want {len(exp.points)}")
    pts, conn, types = vtk_unstructured(o, path)
    if not np.allclose(pts, exp.points, rtol=0, atol=1e-12):
        fail(f"{path}: vtkXdmfReader reads other points")
    if not (types == (29 if quad else 12)).all():
        fail(f"{path}: vtkXdmfReader reads cell types {set(types.tolist())}")
    return check_sampled(path + " (vtkXdmfReader)", pts, conn, exp)


def main():
    args = sys.argv[1:]
    bin_path, strides = args[0], [int(s) for s in args[1].split(",")]
    parts, files, rest = [], [], args[2:]
    while rest:
        a = rest.pop(0)
        if a == "--part":
            name, p = rest.pop(0).split("=", 1)
            parts.append((name, p))
        else:
            files.append(a)
    nx, ny, npts, pts = read_bin(bin_path)
    for path in files:
        base = path.rsplit("/", 1)[-1]
        if path.endswith(".vts"):
            print(json.dumps(check_vts(path, nx, ny, npts, pts)))
            continue
        if path.endswith(".vtp"):
            print(json.dumps(check_vtp(path, nx, ny, npts, pts)))
            continue
        if path.endswith(".xdmf"):
            import os
            here = os.getcwd()
            os.chdir(os.path.dirname(os.path.abspath(path)))
            try:
                m = meshio.read(os.path.basename(path))
            finally:
                os.chdir(here)
        else:
            m = meshio.read(path)
        if base.startswith("fibers"):
            want = grid_points(pts)
            if m.points.shape != want.shape or not np.array_equal(m.points, want):
                fail(f"{path}: {len(m.points)} points, want {len(want)} equal to the fiber points")
            cells = np.concatenate([b.data for b in m.cells if b.type == "hexahedron"])
            ncells = (nx - 1) * (ny - 1) * (npts - 1)
            if len(cells) != ncells or len(m.cells) != 1:
                fail(f"{path}: {len(cells)} cells, want {ncells} hexahedra")
            det = check_cells(path, m.points, cells, (nx, ny, npts))
            r = vtk.vtkXMLUnstructuredGridReader()
            r.SetFileName(path)
            r.Update()
            o = r.GetOutput()
            vp, conn, types = vtk_unstructured(o, path)
            if not np.array_equal(vp, want) or not np.array_equal(conn, cells) or not (types == 12).all():
                fail(f"{path}: vtk reads other points or cells than meshio")
            jac = vtk_hex_jacobian(o)
            if not (jac > 0).all():
                fail(f"{path}: vtkMeshQuality finds {(jac <= 0).sum()} non-positive hexahedra")
            print(json.dumps({"file": path, "points": len(m.points), "cells": len(cells),
                              "type": "hexahedron", "min_det": det, "reader": "meshio+vtk"}))
            continue
        quad = "quad" in base
        exp = Expected([("muscle", bin_path)] + (parts if base.startswith("parts") else []), strides, quad)
        if quad:
            cell_type = "hexahedron20" if path.endswith(".inp") else "hexahedron27"
        else:
            cell_type = "hexahedron"
        if m.points.shape != exp.points.shape or not np.allclose(m.points, exp.points, rtol=0, atol=1e-12):
            fail(f"{path}: {len(m.points)} points, want {len(exp.points)} equal to the fiber points")
        blocks = [b for b in m.cells if b.type == cell_type]
        if len(blocks) != len(m.cells) or not blocks:
            fail(f"{path}: cell blocks {[b.type for b in m.cells]}, want {cell_type}")
        cells = np.concatenate([b.data for b in blocks])
        if len(cells) != exp.ncells():
            fail(f"{path}: {len(cells)} cells, want {exp.ncells()}")
        det = check_sampled(path, m.points, cells, exp)
        info = {"file": path, "points": len(m.points), "cells": len(cells), "type": cell_type,
                "min_det": det, "groups": [n for n, _, _ in exp.parts], "reader": "meshio"}
        names = [n for n, _, _ in exp.parts]
        if path.endswith((".vtu", ".msh", ".xdmf")):
            fd = m.cell_data.get("fiber_direction")
            if fd is None:
                fail(f"{path}: no fiber_direction cell data ({list(m.cell_data)})")
            fd = np.concatenate(fd)
            if not np.allclose(np.linalg.norm(fd, axis=1), 1.0) or (fd[:, 2] <= 0).any():
                fail(f"{path}: fiber_direction not unit or not along +z")
        if path.endswith((".vtu", ".xdmf")):
            group = np.concatenate(m.cell_data["group"]).ravel()
            want = np.concatenate([np.full(c, g) for g, (_, _, c) in enumerate(exp.parts)])
            if not np.array_equal(group, want):
                fail(f"{path}: cell data group does not follow the parts {names}")
        if path.endswith(".msh"):
            missing = [n for n in names if n not in m.field_data]
            if missing:
                fail(f"{path}: no physical group {missing} ({list(m.field_data)})")
            g = check_gmsh(path, exp, cell_type)
            info["reader"] = "meshio" + ("+gmsh" if g is not None else " (gmsh skipped)")
            if g is not None:
                info["gmsh_min_det"] = g
        if path.endswith(".inp"):
            for n in names:
                if n.upper() not in m.cell_sets:
                    fail(f"{path}: no element set {n.upper()} ({list(m.cell_sets)})")
            sizes = [sum(len(a) for a in m.cell_sets[n.upper()]) for n in names]
            if sizes != [c for _, _, c in exp.parts]:
                fail(f"{path}: element sets of sizes {sizes}")
        if path.endswith(".vtu"):
            info["vtk_min_det"] = check_vtk_vtu(path, exp, quad)
            info["reader"] = "meshio+vtk"
        if path.endswith(".xdmf"):
            info["vtk_min_det"] = check_vtk_xdmf(path, exp, quad)
            info["reader"] = "meshio+vtkXdmfReader"
        print(json.dumps(info))


main()
