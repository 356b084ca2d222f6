#!/usr/bin/env python3
"""Independent reader of myomesh outputs (Python standard library only).

Reads an OpenDiHu fiber .bin and, optionally, a VTK structured grid (.vts) written from the
same mesh or the VTK polylines (.vtp) of the same fibers, checks them against each other and prints a JSON summary on stdout. Exits non-zero
with a message on any inconsistency. It shares no code with myomesh: it follows the format
descriptions (OpenDiHu's 72-byte header; VTK XML), so it catches writer bugs the Rust readers
would share.

usage: read_back.py FILE.bin [FILE.vts | FILE.vtp]
"""
import json
import math
import struct
import sys
import xml.etree.ElementTree as ET


def read_bin(path):
    data = open(path, "rb").read()
    if len(data) < 72:
        sys.exit(f"{path}: {len(data)} bytes, shorter than the 72-byte header")
    text = data[:32].decode("latin-1")
    ints = struct.unpack("<10i", data[32:72])
    header_len = ints[0]
    n_fibers, n_points = ints[1], ints[2]
    if "version 2" in text:
        nx, ny = ints[3], ints[4]
    else:
        nx = ny = int(round(math.sqrt(n_fibers)))
    if nx * ny != n_fibers:
        sys.exit(f"{path}: {nx}x{ny} fibers but the header says {n_fibers}")
    start = 32 + header_len
    want = start + n_fibers * n_points * 24
    if len(data) != want:
        sys.exit(f"{path}: {len(data)} bytes, header implies {want}")
    values = struct.unpack(f"<{n_fibers * n_points * 3}d", data[start:])
    fibers = [
        [tuple(values[(f * n_points + k) * 3:(f * n_points + k) * 3 + 3]) for k in range(n_points)]
        for f in range(n_fibers)
    ]
    for f, fiber in enumerate(fibers):
        for k, p in enumerate(fiber):
            if not all(math.isfinite(c) for c in p):
                sys.exit(f"{path}: fiber {f} point {k} is not finite: {p}")
    return {"text": text, "ints": ints, "nx": nx, "ny": ny, "n_points": n_points, "fibers": fibers}


def read_vts(path):
    root = ET.parse(path).getroot()
    if root.get("type") != "StructuredGrid":
        sys.exit(f"{path}: VTKFile type {root.get('type')!r}, expected StructuredGrid")
    grid = root.find("StructuredGrid")
    extent = [int(v) for v in grid.get("WholeExtent").split()]
    dims = [extent[1] - extent[0] + 1, extent[3] - extent[2] + 1, extent[5] - extent[4] + 1]
    arrays = {}
    for section in ("Points", "PointData", "CellData"):
        node = grid.find(f"Piece/{section}")
        if node is None:
            continue
        for a in node.findall("DataArray"):
            if a.get("format") != "ascii":
                sys.exit(f"{path}: DataArray {a.get('Name')} is not ascii")
            vals = [float(v) for v in a.text.split()]
            arrays[(section, a.get("Name") or "Points")] = (int(a.get("NumberOfComponents") or 1), vals)
    comps, pts = next(v for k, v in arrays.items() if k[0] == "Points")
    n = dims[0] * dims[1] * dims[2]
    if comps != 3 or len(pts) != 3 * n:
        sys.exit(f"{path}: {len(pts)} point values for dims {dims}")
    cells = max(dims[0] - 1, 1) * max(dims[1] - 1, 1) * max(dims[2] - 1, 1)
    for (section, name), (c, vals) in arrays.items():
        want = (n if section == "PointData" else cells) * c
        if section != "Points" and len(vals) != want:
            sys.exit(f"{path}: {section} {name} has {len(vals)} values, want {want}")
    points = [tuple(pts[3 * q:3 * q + 3]) for q in range(n)]
    return {"dims": dims, "points": points, "arrays": {f"{s}/{k}": len(v[1]) for (s, k), v in arrays.items()}}


def read_vtp(path):
    """Polylines of a VTK PolyData file: the list of point lists, and the line data arrays."""
    root = ET.parse(path).getroot()
    if root.get("type") != "PolyData":
        sys.exit(f"{path}: VTKFile type {root.get('type')!r}, expected PolyData")
    piece = root.find("PolyData/Piece")
    n_points, n_lines = int(piece.get("NumberOfPoints")), int(piece.get("NumberOfLines"))
    def values(node):
        if node.get("format") != "ascii":
            sys.exit(f"{path}: DataArray {node.get('Name')} is not ascii")
        return [float(v) for v in node.text.split()]
    pts = values(piece.find("Points/DataArray"))
    if len(pts) != 3 * n_points:
        sys.exit(f"{path}: {len(pts)} point values for {n_points} points")
    arrays = {a.get("Name"): a for a in piece.findall("Lines/DataArray")}
    conn = [int(v) for v in values(arrays["connectivity"])]
    offsets = [int(v) for v in values(arrays["offsets"])]
    if len(offsets) != n_lines or offsets[-1] != len(conn):
        sys.exit(f"{path}: {len(offsets)} offsets for {n_lines} lines, last {offsets[-1]} vs {len(conn)}")
    lines, start = [], 0
    for end in offsets:
        lines.append([tuple(pts[3 * q:3 * q + 3]) for q in conn[start:end]])
        start = end
    data = {}
    cell = piece.find("CellData")
    if cell is not None:
        for a in cell.findall("DataArray"):
            v = values(a)
            if len(v) != n_lines:
                sys.exit(f"{path}: line data {a.get('Name')} has {len(v)} values for {n_lines} lines")
            data[a.get("Name")] = v
    return lines, data


def main():
    if len(sys.argv) == 3 and sys.argv[2].endswith(".vtp"):
        b = read_bin(sys.argv[1])
        lines, data = read_vtp(sys.argv[2])
        if len(lines) != len(b["fibers"]):
            sys.exit(f"vtp has {len(lines)} lines, bin {len(b['fibers'])} fibers")
        worst = max(max(abs(a - c) for p, q in zip(l, f) for a, c in zip(p, q)) for l, f in zip(lines, b["fibers"]))
        if worst > 1e-9 * 1e3:
            sys.exit(f"vtp and bin disagree by {worst}")
        z_monotone = all(all(f[k + 1][2] > f[k][2] for k in range(len(f) - 1)) for f in b["fibers"])
        print(json.dumps({"nx": b["nx"], "ny": b["ny"], "n_points": b["n_points"], "lines": len(lines),
                          "line_data": sorted(data), "max_difference": worst, "z_monotone": z_monotone}))
        return
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__)
    b = read_bin(sys.argv[1])
    out = {
        "header": b["text"],
        "ints": list(b["ints"]),
        "nx": b["nx"],
        "ny": b["ny"],
        "n_points": b["n_points"],
        "first_point": b["fibers"][0][0],
        "last_point": b["fibers"][-1][-1],
    }
    if len(sys.argv) == 3:
        v = read_vts(sys.argv[2])
        nx, ny, nz = v["dims"]
        if (nx, ny, nz) != (b["nx"], b["ny"], b["n_points"]):
            sys.exit(f"vts dims {v['dims']} != bin {b['nx']}x{b['ny']}x{b['n_points']}")
        worst = 0.0
        for k in range(nz):
            for j in range(ny):
                for i in range(nx):
                    p = v["points"][(k * ny + j) * nx + i]
                    q = b["fibers"][j * nx + i][k]
                    worst = max(worst, max(abs(a - c) for a, c in zip(p, q)))
        if worst > 1e-9 * max(1.0, max(abs(c) for p in v["points"] for c in p)):
            sys.exit(f"vts and bin disagree by {worst}")
        out["vts_dims"] = v["dims"]
        out["vts_arrays"] = v["arrays"]
        out["max_difference"] = worst
    print(json.dumps(out))


if __name__ == "__main__":
    main()
