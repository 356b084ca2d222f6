#!/usr/bin/env python3
"""Independent read-back of myomesh's mesh exports (issue 10), with meshio and the stdlib.

usage: read_meshes.py FIBERS.bin SX,SY,SZ FILE...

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
Prints one JSON line per file; exits non-zero with a message on the first failure.
"""
import json, math, struct, sys
import xml.etree.ElementTree as ET

try:
    import meshio
    import numpy as np
except ImportError as e:  # the test must fail loudly, not skip
    sys.exit(f"meshio/numpy missing ({e}): pip install meshio")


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


def check_vts(path, nx, ny, npts, pts):
    root = ET.parse(path).getroot()
    grid = root.find("StructuredGrid")
    ext = list(map(int, grid.get("WholeExtent").split()))
    if ext != [0, nx - 1, 0, ny - 1, 0, npts - 1]:
        fail(f"{path}: extent {ext}")
    arr = root.find(".//Points/DataArray")
    v = np.array(arr.text.split(), dtype=float).reshape(-1, 3)
    want = np.array([pts[j, i, k] for k in range(npts) for j in range(ny) for i in range(nx)])
    if v.shape != want.shape or not np.array_equal(v, want):
        fail(f"{path}: points differ from the fiber file")
    return {"file": path, "points": len(v)}


def main():
    bin_path, strides = sys.argv[1], [int(s) for s in sys.argv[2].split(",")]
    nx, ny, npts, pts = read_bin(bin_path)
    for path in sys.argv[3:]:
        base = path.rsplit("/", 1)[-1]
        if path.endswith(".vts"):
            print(json.dumps(check_vts(path, nx, ny, npts, pts)))
            continue
        m = meshio.read(path)
        if base.startswith("fibers"):
            want = np.array([pts[j, i, k] for k in range(npts) for j in range(ny) for i in range(nx)])
            dims, cell_type, ncorner = (nx, ny, npts), "hexahedron", 8
        else:
            quad = base.startswith("quad")
            f = quad_indices if quad else stride_indices
            ix, iy, iz = f(nx, strides[0]), f(ny, strides[1]), f(npts, strides[2])
            want = expected_nodes(pts, ix, iy, iz)
            dims = (len(ix), len(iy), len(iz))
            if quad:
                cell_type = "hexahedron20" if path.endswith(".inp") else "hexahedron27"
            else:
                cell_type = "hexahedron"
        if m.points.shape != want.shape or not np.allclose(m.points, want, rtol=0, atol=1e-12):
            fail(f"{path}: {len(m.points)} points, want {len(want)} equal to the fiber points")
        blocks = [b for b in m.cells if b.type == cell_type]
        if len(blocks) != len(m.cells) or not blocks:
            fail(f"{path}: cell blocks {[b.type for b in m.cells]}, want {cell_type}")
        cells = np.concatenate([b.data for b in blocks])
        span = 2 if cell_type != "hexahedron" else 1
        ncells = ((dims[0] - 1) // span) * ((dims[1] - 1) // span) * ((dims[2] - 1) // span)
        if len(cells) != ncells:
            fail(f"{path}: {len(cells)} cells, want {ncells}")
        det = check_cells(path, m.points, cells, dims)
        info = {"file": path, "points": len(m.points), "cells": len(cells), "type": cell_type,
                "min_det": det}
        if path.endswith((".vtu", ".msh")):
            fd = m.cell_data.get("fiber_direction")
            if fd is None:
                fail(f"{path}: no fiber_direction cell data ({list(m.cell_data)})")
            fd = np.concatenate(fd)
            if not np.allclose(np.linalg.norm(fd, axis=1), 1.0) or (fd[:, 2] <= 0).any():
                fail(f"{path}: fiber_direction not unit or not along +z")
        if path.endswith(".msh") and "muscle" not in m.field_data:
            fail(f"{path}: no physical group 'muscle' ({list(m.field_data)})")
        if path.endswith(".inp") and "MUSCLE" not in m.cell_sets:
            fail(f"{path}: no element set MUSCLE ({list(m.cell_sets)})")
        print(json.dumps(info))


main()
