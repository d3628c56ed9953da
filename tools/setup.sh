#!/usr/bin/env bash
# Installs what fenform needs, idempotently: Debian's dolfinx and friends, a venv
# that sees them (--system-site-packages), and the pip dependencies with numpy
# pinned to the system's version (a newer numpy breaks Debian's petsc4py).
# libopenblas0-serial: an optimised BLAS for MUMPS (Debian's default is the reference BLAS:
# a 28 k-dof LU took 0.27 s with it, 0.12 s with OpenBLAS).
# libegl1, libegl-mesa0, libgl1-mesa-dri: off-screen OpenGL (EGL, Mesa's software renderer) for
# pyvista's pictures on a machine without a display.
# A second run installs nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
APT_PACKAGES="python3-dolfinx-real python3-gmsh python3-scipy python3-venv python3-pip python3-mpi4py mpi-default-bin libopenblas0-serial libegl1 libegl-mesa0 libgl1-mesa-dri"

missing=()
for p in $APT_PACKAGES; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV (system site packages visible)"
  /usr/bin/python3 -m venv --system-site-packages "$VENV"
fi

stamp="$VENV/.fenform-installed"
want=$(cat pyproject.toml tools/setup.sh | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "setup: installing fenform and its pip dependencies into $VENV"
  constraints="$VENV/constraints.txt"
  /usr/bin/python3 -c 'import numpy; print(f"numpy=={numpy.__version__}")' > "$constraints"
  PIP_CONSTRAINT="$constraints" "$VENV/bin/python" -m pip install -q --disable-pip-version-check -e ".[test]"
  echo "$want" > "$stamp"
fi
"$VENV/bin/python" -c 'import dolfinx, fenform, matplotlib, meshio, pytest, pyvista' || { echo "setup: the environment is broken" >&2; exit 1; }
