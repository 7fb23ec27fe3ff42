#!/usr/bin/env bash
# Install agf-net and everything it needs on a fresh Debian/Ubuntu machine into ./.venv.
# System packages: SuiteSparse (for scikit-sparse/CHOLMOD), a C compiler, Python headers, venv.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
need=""
[ -f /usr/include/suitesparse/cholmod.h ] || need="$need libsuitesparse-dev"
command -v gcc >/dev/null 2>&1 || need="$need gcc"
python3 -c "import venv, ensurepip" >/dev/null 2>&1 || need="$need python3-venv"
python3 -c "import sysconfig, os, sys; sys.exit(0 if os.path.exists(os.path.join(sysconfig.get_paths()['include'], 'Python.h')) else 1)" || need="$need python3-dev"
if [ -n "$need" ]; then
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $need
fi
[ -x .venv/bin/python ] || python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[test,sweep]"
.venv/bin/python -c "import agf_net.solvers.linalg as l; print('agf-net installed; linear algebra backend:', l.default_backend())"
