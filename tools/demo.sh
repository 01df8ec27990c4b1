#!/usr/bin/env bash
# `make demo`: simulated BMS, conveyor PLC, HC10 arm, RS-485 I/O modules and CANopen wheel drives, gatewayd on
# etc/gatewayd.yaml, and a live `gatewayctl dump conveyor --watch`. Ctrl-C (or DEMO_SECONDS running out) stops
# everything and removes the map's segments, so no process or segment is left behind.
# `make demo-devices` (DEMO_WRITERS=0): the same devices and gatewayd, but none of the demo's own writers (the
# conveyor hold, the wheel enable and twist), so that ROS nodes (docs/ros.md) are the only commanding side.
set -uo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
MAP=${MAP:-etc/gatewayd.yaml}
DEMO_SECONDS=${DEMO_SECONDS:-0}
DEMO_WRITERS=${DEMO_WRITERS:-1}
run=$(mktemp -d -t gatewayd-demo.XXXXXX)
sock=$run/control.sock
sim_pid=""; gw_pid=""; hold_pid=""; wheels_pid=""; drives_pid=""; bms_pid=""; rtu=/tmp/gatewayd-demo/rs485

cleanup() {
  trap - EXIT INT TERM
  [ -n "$hold_pid" ] && kill -TERM "$hold_pid" 2>/dev/null && wait "$hold_pid" 2>/dev/null
  [ -n "$wheels_pid" ] && kill -TERM "$wheels_pid" 2>/dev/null && wait "$wheels_pid" 2>/dev/null
  [ -n "$gw_pid" ] && kill -TERM "$gw_pid" 2>/dev/null && wait "$gw_pid" 2>/dev/null
  [ -n "$sim_pid" ] && kill -TERM "$sim_pid" 2>/dev/null && wait "$sim_pid" 2>/dev/null
  [ -n "$drives_pid" ] && kill -TERM "$drives_pid" 2>/dev/null && wait "$drives_pid" 2>/dev/null
  [ -n "$bms_pid" ] && kill -TERM "$bms_pid" 2>/dev/null && wait "$bms_pid" 2>/dev/null
  "$BIN/gatewayctl" --config "$MAP" clean >/dev/null
  rmdir "$(dirname "$rtu")" 2>/dev/null
  echo "demo stopped; logs were in $run (removed)"
  rm -rf "$run"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

rtu=/tmp/gatewayd-demo/rs485   # the RS-485 line's device in etc/gatewayd.yaml: a pty the simulator opens
mkdir -p "$(dirname "$rtu")"
"$BIN/python" -m tools.sim --config "$MAP" --rtu "$rtu" >"$run/sim.log" 2>&1 &
sim_pid=$!
# Both wheel drives (CiA 402, nodes 2 and 3) in one process behind one slcan pty pair: bus can0 of the map.
"$BIN/python" -m tools.sim.cia402 --slcan /tmp/gatewayd-demo/can0 --nodes 2,3 >"$run/drives.log" 2>&1 &
drives_pid=$!
# The battery's JBD BMS on a pty behind bus bms_uart's device (docs/devices/bms.md); its battery model runs
# 60x real time so the charge visibly falls.
"$BIN/python" -m tools.sim.bms --protocol jbd --link /tmp/gatewayd-demo/bms --speed 60 >"$run/bms.log" 2>&1 &
bms_pid=$!
"$BIN/python" -m tools.wait_port --map "$MAP" --timeout 20 || { cat "$run/sim.log" "$run/drives.log" "$run/bms.log"; exit 1; }

# The BMS's energy counter keeps its state file in the run folder (on the robot: systemd's StateDirectory).
STATE_DIRECTORY="$run" "$BIN/gatewayd" --config "$MAP" --control-socket "$sock" --log json >"$run/gatewayd.log" 2>&1 &
gw_pid=$!
for _ in $(seq 100); do
  "$BIN/gatewayctl" --config "$MAP" status --socket "$sock" >/dev/null 2>&1 && break
  kill -0 "$gw_pid" 2>/dev/null || { cat "$run/gatewayd.log"; exit 1; }
  sleep 0.1
done

if [ "$DEMO_WRITERS" = 0 ]; then
  echo "gatewayd is running (pid $gw_pid) on $MAP with every simulated device and no writer: command it from ROS"
  echo "(docs/ros.md) or gatewayctl write; 'gatewayctl status --socket $sock' shows it. Ctrl-C stops everything."
  if [ "$DEMO_SECONDS" -gt 0 ]; then
    sleep "$DEMO_SECONDS"
    "$BIN/gatewayctl" --config "$MAP" status --socket "$sock"
  else
    wait "$gw_pid"
  fi
  exit 0
fi

# Commission the belt as a technician would: hold a setpoint in the deadman-guarded command segment (the
# sequence keeps advancing, like a hold-to-run button); the PLC ramps the belt to it. Released at the end,
# the deadman writes the safe values and the belt stops.
"$BIN/gatewayctl" --config "$MAP" write conveyor_cmd speed_setpoint=1.2 --hold >"$run/hold.log" 2>&1 &
hold_pid=$!
# Drive the robot as navigation would: enable both wheel drives (a wheel_ctl pulse), then hold a slow forward
# twist in the deadman-guarded wheel_cmd segment. When the demo ends the hold stops, the deadman fires and
# gatewayd stops both wheels (zero velocity and quick stop).
# `enable` is a once field: it acts on a change to true, so it is pulsed false -> true (segments left by an
# earlier run may still hold true, which would be no edge), and retried until the drives have booted.
for _ in $(seq 50); do
  "$BIN/gatewayctl" --config "$MAP" write wheel_ctl enable=false >>"$run/wheels.log" 2>&1 || true
  "$BIN/gatewayctl" --config "$MAP" write wheel_ctl enable=true >>"$run/wheels.log" 2>&1 && break
  sleep 0.2
done
"$BIN/gatewayctl" --config "$MAP" write wheel_cmd linear=0.2 angular=0.0 --hold >>"$run/wheels.log" 2>&1 &
wheels_pid=$!
echo "gatewayd is running (pid $gw_pid). Showing 'gatewayctl dump conveyor --watch'; Ctrl-C stops the demo."
if [ "$DEMO_SECONDS" -gt 0 ]; then
  timeout --foreground "$DEMO_SECONDS" "$BIN/gatewayctl" --config "$MAP" dump conveyor --watch
  "$BIN/gatewayctl" --config "$MAP" status --socket "$sock"
  "$BIN/gatewayctl" --config "$MAP" dump wheels
  "$BIN/gatewayctl" --config "$MAP" dump bms
else
  "$BIN/gatewayctl" --config "$MAP" dump conveyor --watch
fi
exit 0
