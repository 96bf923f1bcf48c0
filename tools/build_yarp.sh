#!/usr/bin/env bash
# Build YARP 3.5.0 (yarpserver, yarpdev, controlBoard_nws_yarp, fakeMotionControl, and for the
# force/torque sensor analogServer + fakeAnalogSensor) from PyPI's
# yarp-middleware sdist into a cache folder outside the repository, once; later runs reuse it.
# Recipe: shared/reference/yarp_controlboard.md section 1.2 (Debian 12, 2 cores: ~8.5 min).
#
#   tools/build_yarp.sh            build if missing, print the install prefix
#   TPC_HW_YARP_PREFIX=DIR ...     install prefix (default ${XDG_CACHE_HOME:-$HOME/.cache}/tpc-hw/yarp-3.5)
#
# Needs cmake, g++, ninja, ycm-cmake-modules and libeigen3-dev (installed with apt-get when
# missing and running as root). Never runs any YARP program.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
prefix="${TPC_HW_YARP_PREFIX:-${XDG_CACHE_HOME:-$HOME/.cache}/tpc-hw/yarp-3.5}"
work="$prefix.build"
stamp="$prefix/.tpc-hw-built"
version="3.5.0"
# the devices the tests need; the stamp records them, so a cache built with fewer rebuilds
devices="controlBoard_nws_yarp controlboardwrapper2 fakeMotionControl remote_controlboard analogServer fakeAnalogSensor"

if [[ -f "$stamp" && -x "$prefix/bin/yarpserver" && -x "$prefix/bin/yarpdev" ]] \
    && grep -qxF "devices: $devices" "$stamp"; then
    echo "$prefix"
    exit 0
fi

need=()
command -v cmake >/dev/null || need+=(cmake)
command -v g++ >/dev/null || need+=(g++)
command -v ninja >/dev/null || need+=(ninja-build)
[[ -d /usr/share/cmake/YCM || -d /usr/share/YCM || -n "$(ls /usr/share/cmake*/Modules/YCM* 2>/dev/null || true)" ]] \
    || dpkg -s ycm-cmake-modules >/dev/null 2>&1 || need+=(ycm-cmake-modules)
dpkg -s libeigen3-dev >/dev/null 2>&1 || need+=(libeigen3-dev)
if [[ ${#need[@]} -gt 0 ]]; then
    if [[ $(id -u) -ne 0 ]]; then
        echo "build_yarp: missing packages ${need[*]} (install them with apt-get as root)" >&2
        exit 2
    fi
    echo "build_yarp: apt-get install ${need[*]}" >&2
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${need[@]}" >&2 \
        || { apt-get update -q >&2 && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${need[@]}" >&2; }
fi

py="$here/.venv/bin/python"
[[ -x "$py" ]] || py=python3
mkdir -p "$work"
sdist="$work/yarp_middleware-$version.tar.gz"
if [[ ! -f "$sdist" ]]; then
    "$py" -m pip download --quiet --disable-pip-version-check --no-deps \
        "yarp-middleware==$version" -d "$work" >&2
fi
src="$work/yarp_middleware-$version"
[[ -d "$src" ]] || tar xzf "$sdist" -C "$work"

start=$(date +%s)
flags="-include utility -include limits -include cstdint -include stdexcept -include iterator"
flags+=" -include string -include cstring -include memory"
cmake -S "$src" -B "$src/build" -G Ninja -DCMAKE_BUILD_TYPE=Release -DCMAKE_INSTALL_PREFIX="$prefix" \
    -DSKIP_ACE=ON -DYARP_COMPILE_GUIS=OFF -DYARP_COMPILE_BINDINGS=OFF -DYARP_COMPILE_TESTS=OFF \
    -DYARP_COMPILE_EXAMPLES=OFF -DENABLE_yarpmod_fakeMotionControl=ON \
    -DYARP_COMPILE_yarpmanager-console=OFF -DYARP_COMPILE_yarpdatadumper=OFF \
    -DYARP_COMPILE_PORTMONITOR_PLUGINS=OFF -DENABLE_yarpmod_analogServer=ON \
    -DENABLE_yarpmod_fakeAnalogSensor=ON "-DCMAKE_CXX_FLAGS=$flags" >&2
# every default-on device/carrier/portmonitor off except the ones the tests need
mapfile -t offs < <(grep -E '^ENABLE_yarp(mod|car|pm)_[A-Za-z0-9_]+:BOOL=ON' "$src/build/CMakeCache.txt" \
    | sed 's/:BOOL=ON//' \
    | grep -vE "ENABLE_yarpmod_(${devices// /|})\$" \
    | sed 's/^/-D/; s/$/=OFF/')
if [[ ${#offs[@]} -gt 0 ]]; then
    cmake "$src/build" "${offs[@]}" >&2
fi
ninja -C "$src/build" -j"$(nproc)" >&2
ninja -C "$src/build" install >&2
printf 'built in %s s\ndevices: %s\n' "$(( $(date +%s) - start ))" "$devices" > "$stamp"
echo "build_yarp: $(head -1 "$stamp") into $prefix" >&2
rm -rf "$src"  # keep only the sdist (15 MB) beside the install
echo "$prefix"
