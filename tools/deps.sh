#!/usr/bin/env bash
# Install the Debian packages the test suite needs, only those missing: gcc, socat, systemd-analyze, strace, and ROS 1
# (Debian's own roscpp, catkin, roscore, rostopic and the message packages the generated ROS 1 package uses).
set -euo pipefail
need=()
command -v gcc >/dev/null || need+=(gcc libc6-dev)
command -v socat >/dev/null || need+=(socat)
command -v systemd-analyze >/dev/null || need+=(systemd)
command -v strace >/dev/null || need+=(strace)   # the unit's syscall filter against a trace of the daemon
command -v g++ >/dev/null || need+=(g++)
command -v cmake >/dev/null || need+=(cmake)
command -v catkin_make >/dev/null || need+=(catkin)
command -v roscore >/dev/null || need+=(ros-core-dev)
command -v rostopic >/dev/null || need+=(python3-rostopic)
for pkg in libmodbus-dev libroscpp-dev libstd-msgs-dev libsensor-msgs-dev libgeometry-msgs-dev libdiagnostic-msgs-dev \
           python3-genmsg python3-gencpp python3-genpy \
           python3-sensor-msgs python3-geometry-msgs python3-diagnostic-msgs; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need+=("$pkg")
done
[ ${#need[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ]; then
  # Not root: say what is missing; the tests that need it skip and say so.
  echo "tools/deps.sh: missing ${need[*]}; 'sudo apt-get install ${need[*]}' runs the tests that need them" >&2
  exit 0
fi
echo "tools/deps.sh: installing ${need[*]}" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${need[@]}" >/dev/null
