#!/usr/bin/env bash
# Install the package into ./install the way `colcon build --merge-install --symlink-install`
# lays out an ament_python package:
#   install/share/ament_index/resource_index/packages/remote_ros   (ament index marker)
#   install/share/remote_ros/package.xml, install/share/remote_ros/{config,launch}/* (real
#       directories, one symlink per file: ros2launch's os.walk does not follow directory links)
#   install/lib/remote_ros/<executables>                             (where `ros2 run` looks)
#   install/lib/python3.11/site-packages/<packages>                  (symlinks to the sources)
#   install/setup.bash                                               (the overlay environment)
# Python packages are symlinked, so edits to the sources are live without reinstalling.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="$ROOT/.venv/bin/python"
PREFIX="$ROOT/install"
SITE="$PREFIX/lib/python3.11/site-packages"
BUILD="$ROOT/build/remote_ros"

rm -rf "$PREFIX.tmp" "$BUILD"
mkdir -p "$BUILD"
cd "$ROOT"
"$PY" setup.py -q egg_info --egg-base "$BUILD" build --build-base "$BUILD/build" \
    install --prefix "$PREFIX.tmp" --record "$BUILD/install.log" \
    --single-version-externally-managed >"$BUILD/setup.log" 2>&1 \
    || { cat "$BUILD/setup.log" >&2; echo "install_overlay: setup.py install failed" >&2; exit 1; }
for pkg in remote_core msg_bridge remote_ros; do
    rm -rf "${SITE/$PREFIX/$PREFIX.tmp}/$pkg"
    ln -s "$ROOT/$pkg" "${SITE/$PREFIX/$PREFIX.tmp}/$pkg"
done
# share/remote_ros/{config,launch} stay real directories, as colcon installs them: ros2launch
# finds launch files with os.walk, which does not follow a directory symlink. Each file setup.py
# installed there becomes a symlink to its source (colcon --symlink-install), so edits are live;
# a new file needs `make setup` again.
for dir in config launch; do
    for installed in "$PREFIX.tmp/share/remote_ros/$dir"/*; do
        ln -sfn "$ROOT/$dir/$(basename "$installed")" "$installed"
    done
done
cp "$ROOT/scripts/setup.bash" "$PREFIX.tmp/setup.bash"
rm -rf "$PREFIX"
mv "$PREFIX.tmp" "$PREFIX"
