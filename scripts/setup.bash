# remote_ros overlay environment (installed as install/setup.bash by `make setup`).
# Like a colcon overlay's setup.bash: after `source install/setup.bash` the shell has the
# project's Python (.venv), the `remote` command and the ROS executables on PATH, and an
# ament index (AMENT_PREFIX_PATH) that resolves the package `remote_ros`.
_remote_prefix="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
_remote_root="$(dirname "$_remote_prefix")"
# shellcheck disable=SC1091
VIRTUAL_ENV_DISABLE_PROMPT="${VIRTUAL_ENV_DISABLE_PROMPT:-1}" source "$_remote_root/.venv/bin/activate"
case ":${AMENT_PREFIX_PATH:-}:" in
    *":$_remote_prefix:"*) ;;
    *) export AMENT_PREFIX_PATH="$_remote_prefix${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
case ":${PYTHONPATH:-}:" in
    *":$_remote_prefix/lib/python3.11/site-packages:"*) ;;
    *) export PYTHONPATH="$_remote_prefix/lib/python3.11/site-packages${PYTHONPATH:+:$PYTHONPATH}" ;;
esac
case ":$PATH:" in
    *":$_remote_prefix/lib/remote_ros:"*) ;;
    *) export PATH="$_remote_prefix/lib/remote_ros:$PATH" ;;
esac
if [ -f "$_remote_prefix/share/remote_ros/config/fastdds_large_images.xml" ] \
        && [ -z "${FASTRTPS_DEFAULT_PROFILES_FILE:-}" ]; then
    export FASTRTPS_DEFAULT_PROFILES_FILE="$_remote_prefix/share/remote_ros/config/fastdds_large_images.xml"
fi
unset _remote_prefix _remote_root
