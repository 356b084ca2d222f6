#!/usr/bin/env bash
# Installs the system packages myomesh builds against (Open MPI, libclang) on Debian/Ubuntu.
# Does nothing when they are already there. Needs root (or sudo).
set -euo pipefail
# The e2e read-back of the mesh exports (tests/tools/read_meshes.py) needs meshio (and numpy),
# h5py (meshio's XDMF reader imports it) and vtk (~100 MB download; 15 s here); gmsh reads the
# .msh files where its wheel installs (a failure is tolerated: the reader then says "SKIP gmsh").
python3 -c "import meshio, h5py" 2>/dev/null || python3 -m pip install -q meshio h5py
python3 -c "import vtk" 2>/dev/null || python3 -m pip install -q vtk
python3 -c "import gmsh" 2>/dev/null || python3 -m pip install -q gmsh \
  || echo "install-deps: gmsh did not install; the MSH read-back uses meshio only" >&2
# The X/GL client libraries are what the vtk and gmsh wheels link against (nothing is drawn:
# the read-back needs no display); a bare Debian image lacks them.
pkgs=(libopenmpi-dev openmpi-bin libclang-dev libgl1 libglu1-mesa libxrender1 libxcursor1 libxft2 libxinerama1)
missing=()
for p in "${pkgs[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
sudo=""
[ "$(id -u)" -eq 0 ] || sudo="sudo"
echo "installing ${missing[*]}" >&2
$sudo apt-get update -qq
# --no-install-recommends: without it libclang-dev pulls 32-bit libc and upgrades libc6.
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
