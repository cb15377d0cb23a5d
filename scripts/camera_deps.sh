# Sourced by scripts/test.sh: the libraries of the camera features (OpenNI2 and libfreenect
# with its fakenect replay library), installed from Debian when missing and this is root (CI).
# Elsewhere it names the packages and the tests run without the camera features. Sets
# KINEHAND_CAMERA_FEATURES for cargo (empty: none).
_have_cameras() {
  [ -e /usr/include/openni2/OniCAPI.h ] && [ -e /usr/include/libfreenect.h ] &&
    [ -e /usr/lib/x86_64-linux-gnu/fakenect/libfreenect.so ]
}
if ! _have_cameras; then
  if [ "$(id -u)" = 0 ] && command -v apt-get > /dev/null; then
    echo "setup: installing the camera libraries (libopenni2-dev libfreenect-dev)" >&2
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -q --no-install-recommends libopenni2-dev libfreenect-dev > /dev/null ||
      { apt-get update -q > /dev/null && apt-get install -y -q --no-install-recommends libopenni2-dev libfreenect-dev > /dev/null; }
  else
    echo "setup: testing without the camera features; they need Debian's libopenni2-dev and libfreenect-dev: sudo apt-get install libopenni2-dev libfreenect-dev" >&2
  fi
fi
if _have_cameras; then
  export KINEHAND_CAMERA_FEATURES="kinehand/openni,kinehand/freenect"
else
  export KINEHAND_CAMERA_FEATURES=""
fi
unset -f _have_cameras
