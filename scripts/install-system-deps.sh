#!/usr/bin/env bash
# System libraries the project needs beyond Python packages: a software OpenGL (EGL or OSMesa)
# for MuJoCo's CPU rendering. Installs them with apt-get when they are missing.
set -euo pipefail

have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }

missing=()
# MuJoCo renders off-screen through EGL (MUJOCO_GL=egl, the default) or, failing that, OSMesa.
# On a CPU, EGL also needs Mesa's software driver, which libegl1 does not pull in.
have_swrast() { compgen -G '/usr/lib/*/dri/swrast_dri.so' >/dev/null; }
if ! { have_lib 'libEGL.so.1' && have_lib 'libOpenGL.so.0' && have_swrast; }; then
    missing+=(libegl1 libopengl0 libgl1-mesa-dri)
fi
have_lib 'libOSMesa.so' || missing+=(libosmesa6)
have_lib 'libgomp.so.1' || missing+=(libgomp1)

if [ ${#missing[@]} -eq 0 ]; then
    exit 0
fi
echo "installing system packages: ${missing[*]}"
if [ "$(id -u)" -ne 0 ]; then
    SUDO=sudo
else
    SUDO=
fi
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
