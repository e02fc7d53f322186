#!/usr/bin/env bash
# Prepare a fresh machine: system libraries, the virtual environment, the package and its extras.
# Idempotent; `make demo` and `make test` call it. Usage: scripts/bootstrap.sh VENV EXTRAS
set -euo pipefail
venv=${1:-.venv}
extras=${2:-test}

as_root() { if [ "$(id -u)" = 0 ]; then "$@"; elif command -v sudo >/dev/null; then sudo "$@"; else
  echo "bootstrap: need root (or sudo) to run: $*" >&2; return 1; fi; }
apt_install() {
  command -v apt-get >/dev/null || { echo "bootstrap: no apt-get; install these by hand: $*" >&2; return 1; }
  echo "bootstrap: installing system packages: $*" >&2
  as_root apt-get install -y -q "$@" >/dev/null 2>&1 || {
    as_root apt-get update -q >/dev/null 2>&1; as_root apt-get install -y -q "$@" >/dev/null; }
}

# pyrealsense2 needs the system libusb
ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || apt_install libusb-1.0-0

py=$(command -v python3.11 || command -v python3)
"$py" -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else 1)' || {
  echo "bootstrap: Python 3.11 is required (pyrealsense2 2.54.2 has no wheel for other versions); found $("$py" --version)" >&2
  exit 1; }
[ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
"$venv/bin/python" -m pip install -q --upgrade pip >/dev/null
"$venv/bin/python" -m pip install -q -e ".[$extras]"

# offscreen rendering: MuJoCo through EGL (Mesa llvmpipe on a CPU machine)
render_ok() { MUJOCO_GL=egl "$venv/bin/python" - <<'PY' >/dev/null 2>&1
import mujoco
m = mujoco.MjModel.from_xml_string('<mujoco><visual><global offwidth="8" offheight="8"/></visual><worldbody><geom size="1"/></worldbody></mujoco>')
r = mujoco.Renderer(m, 8, 8); d = mujoco.MjData(m); mujoco.mj_forward(m, d); r.update_scene(d); r.render()
PY
}
render_ok || { apt_install libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1; render_ok || {
  echo "bootstrap: MuJoCo cannot render offscreen with EGL even after installing Mesa" >&2; exit 1; }; }
echo "bootstrap: ready ($venv, extras: $extras)" >&2
