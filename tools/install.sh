#!/usr/bin/env bash
# Install gatewayd on a Debian board: venv under /opt/gatewayd, map under /etc/gatewayd, the systemd unit.
#
#   sudo tools/install.sh                      # dedicated 'gatewayd' user (our own ROS nodes, later issue)
#   sudo GATEWAYD_USER=ros tools/install.sh    # run as the ROS user: needed with unmodified robin_bridge
#
# Variables: PREFIX (/opt/gatewayd), ETC (/etc/gatewayd), UNIT_DIR (/etc/systemd/system), GATEWAYD_USER,
# SHM_GROUP (group that may read/write segments; default the user's group), NO_SYSTEMCTL=1 to skip systemctl,
# IP_ALLOW (more addresses or subnets for the unit's IP allow-list, space-separated: zenoh peers that connect in),
# PACKAGE (what pip installs: this checkout, or a built wheel), PIP_ARGS (more pip install arguments, e.g.
# "--no-index --find-links /media/usb/wheels" on a board without internet).
set -euo pipefail
src=$(cd "$(dirname "$0")/.." && pwd)
PREFIX=${PREFIX:-/opt/gatewayd}
ETC=${ETC:-/etc/gatewayd}
UNIT_DIR=${UNIT_DIR:-/etc/systemd/system}
USER_NAME=${GATEWAYD_USER:-gatewayd}
PYTHON=${PYTHON:-python3}

[ "$(id -u)" -eq 0 ] || { echo "install.sh: run as root (sudo)" >&2; exit 1; }

if ! id "$USER_NAME" >/dev/null 2>&1; then
  if [ "$USER_NAME" = gatewayd ]; then
    useradd --system --home-dir /nonexistent --shell /usr/sbin/nologin --user-group gatewayd
    echo "created system user gatewayd"
  else
    echo "install.sh: user $USER_NAME does not exist (it should be the user your ROS nodes run as)" >&2
    exit 1
  fi
fi
group=${SHM_GROUP:-$(id -gn "$USER_NAME")}
if getent group dialout >/dev/null && ! id -nG "$USER_NAME" | grep -qw dialout; then
  usermod -a -G dialout "$USER_NAME"   # serial ports (RS-485, the BMS UART)
fi

"$PYTHON" -m venv "$PREFIX/venv"
# shellcheck disable=SC2086 # PIP_ARGS is a list of arguments
"$PREFIX/venv/bin/python" -m pip install -q --upgrade ${PIP_ARGS:-} "${PACKAGE:-$src}"

install -d -m 0755 "$ETC"
if [ ! -e "$ETC/gatewayd.yaml" ]; then
  install -m 0644 "$src/etc/gatewayd.yaml" "$ETC/gatewayd.yaml"
  echo "installed the demo map as $ETC/gatewayd.yaml: edit it for your devices"
fi

install -d -m 0755 "$UNIT_DIR"
sed -e "s#/opt/gatewayd/venv#$PREFIX/venv#g" -e "s#/etc/gatewayd/#$ETC/#g" "$src/systemd/gatewayd.service" \
  > "$UNIT_DIR/gatewayd.service"
chmod 0644 "$UNIT_DIR/gatewayd.service"
dropin="$UNIT_DIR/gatewayd.service.d"
install -d -m 0755 "$dropin"
cat > "$dropin/10-user.conf" <<CONF
# Written by tools/install.sh: who gatewayd runs as (see docs/install.md, "Users and permissions").
[Service]
User=$USER_NAME
Group=$group
CONF

# logind's RemoveIPC=yes (Debian's default) deletes a regular user's /dev/shm objects at its last logout:
# with gatewayd running as the ROS user, an SSH logout would delete every segment.
LOGIND_DIR=${LOGIND_DIR:-/etc/systemd/logind.conf.d}
install -d -m 0755 "$LOGIND_DIR"
printf '# Written by tools/install.sh: keep gatewayd segments across logouts (docs/install.md).\n[Login]\nRemoveIPC=no\n' \
  > "$LOGIND_DIR/gatewayd.conf"

"$PREFIX/venv/bin/gatewayctl" validate "$ETC/gatewayd.yaml" || echo "warning: $ETC/gatewayd.yaml has errors; fix them before starting"

# The unit allows IP to loopback only; the map's Modbus hosts and zenoh endpoints are allowed here, each as a
# single address (docs/install.md, "The unit"). Host names are resolved now: re-run this script if they move.
allow=()
for net in ${IP_ALLOW:-}; do allow+=(--allow "$net"); done
if "$PREFIX/venv/bin/gatewayctl" unit-network "$ETC/gatewayd.yaml" "${allow[@]}" -o "$dropin/20-network.conf.new"; then
  mv "$dropin/20-network.conf.new" "$dropin/20-network.conf"
  chmod 0644 "$dropin/20-network.conf"
else
  rm -f "$dropin/20-network.conf.new"
  echo "warning: $dropin/20-network.conf not written (the map has errors) and left as it was: on a first" \
       "install gatewayd reaches loopback only; fix the map and run this script again" >&2
fi
if [ -z "${NO_SYSTEMCTL:-}" ]; then
  systemctl daemon-reload
  systemctl enable gatewayd.service
  echo "enabled gatewayd.service; start it with: systemctl start gatewayd"
fi
echo "gatewayd runs as $USER_NAME:$group; check a running system with: $PREFIX/venv/bin/gatewayctl doctor"
