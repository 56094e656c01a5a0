#!/usr/bin/env bash
# Builds the PCL baseline peer (benchmark only, not CI): benches/pcl_peer/build/pcl_peer.
# Installs Debian's libpcl-dev with apt-get when it is missing (needs root; a few minutes).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"

pcl_module() {
    # Debian names the module pcl_segmentation (unversioned) or pcl_segmentation-1.N.
    for m in pcl_segmentation $(pkg-config --list-all 2>/dev/null | awk '/^pcl_segmentation-1\./ {print $1}'); do
        if pkg-config --exists "$m" 2>/dev/null; then
            echo "$m"
            return 0
        fi
    done
    return 1
}

if ! module="$(pcl_module)"; then
    echo "== libpcl-dev missing: installing it with apt-get"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update
    apt-get install -y --no-install-recommends libpcl-dev pkg-config g++
    module="$(pcl_module)"
fi
echo "== PCL $(pkg-config --modversion "$module") ($module)"

io_module="${module/segmentation/io}"
features_module="${module/segmentation/features}"
mkdir -p "$here/build"
# shellcheck disable=SC2046
g++ -std=c++17 -O2 -DNDEBUG -o "$here/build/pcl_peer" "$here/pcl_peer.cpp" \
    $(pkg-config --cflags --libs "$module" "$io_module" "$features_module")
echo "== built $here/build/pcl_peer"
