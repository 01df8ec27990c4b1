#!/usr/bin/env bash
# Install the Debian packages the test suite needs, only those missing (gcc, socat, systemd-analyze).
set -euo pipefail
need=()
command -v gcc >/dev/null || need+=(gcc libc6-dev)
command -v socat >/dev/null || need+=(socat)
command -v systemd-analyze >/dev/null || need+=(systemd)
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
