# Device profile: the Yaskawa HC10 arm as its controller exposes it to an external Modbus master.
# Register map: docs/devices/hc10.md (the simulator's map, not Yaskawa's: a real YRC1000 exposes what its
# integrator mapped). Zero-based protocol addresses. Format: docs/profiles.md.
#
# Four segments, as the ROBIN paper's four topics: kinematic state to ROS, controller status with the
# command handshake to ROS, level commands (servos, override, hold) from ROS, and the command block from ROS.
description: Yaskawa HC10 arm over Modbus TCP - joints, TCP pose, status, level commands, command block with handshake
parameters:
  deadman:
    type: DURATION
    default: 500ms
    description: without a writer advance on hc10_cmd for this long the arm is held (hold on, override 0)
  joint_min: {type: REAL, default: -3.66, unit: rad, description: lowest joint target accepted (others are refused)}
  joint_max: {type: REAL, default: 3.66, unit: rad, description: highest joint target accepted (others are refused)}
poll: 20ms
types:
  Hc10Pose:                       # the tool centre point in the robot base frame
    members:
      x:  {type: REAL, offset: 0}  # m
      y:  {type: REAL, offset: 2}
      z:  {type: REAL, offset: 4}
      rx: {type: REAL, offset: 6}  # rad, fixed-axis X-Y-Z angles
      ry: {type: REAL, offset: 8}
      rz: {type: REAL, offset: 10}
segments:
  # Device -> ROS: where the arm is. With hc10_status this is one read of input registers 0..45.
  hc10_state:
    direction: to_ros
    fields:
      joints:     {type: "ARRAY[0..5] OF REAL", from: {input: 0, encoding: float32}, unit: rad}
      velocities: {type: "ARRAY[0..5] OF REAL", from: {input: 12, encoding: float32}, unit: rad/s}
      tcp:        {type: Hc10Pose, from: {input: 30}}
      heartbeat:  {type: UINT, from: {input: 28}}
  # Device -> ROS: the controller's status word and alarm, and the command handshake: accepted_id and
  # done_id echo the cmd_id of hc10_motion when the arm takes and when it finishes a command.
  hc10_status:
    direction: to_ros
    fields:
      status_word:    {type: UINT, from: {input: 24}}
      servo_on:       {type: BOOL, from: {input: 24, bit: 0}}
      running:        {type: BOOL, from: {input: 24, bit: 1}}
      alarm:          {type: BOOL, from: {input: 24, bit: 2}}
      estop:          {type: BOOL, from: {input: 24, bit: 3}}
      in_position:    {type: BOOL, from: {input: 24, bit: 4}}
      remote:         {type: BOOL, from: {input: 24, bit: 5}}
      hold:           {type: BOOL, from: {input: 24, bit: 6}}
      busy:           {type: BOOL, from: {input: 24, bit: 7}}
      alarm_code:     {type: UINT, from: {input: 25}}
      job:            {type: UINT, from: {input: 26}}
      speed_override: {type: UINT, from: {input: 27}, unit: "%"}
      accepted_id:    {type: UINT, from: {input: 42}}
      done_id:        {type: UINT, from: {input: 43}}
      cmd_state:      {type: UINT, from: {input: 44}}
      cmd_error:      {type: UINT, from: {input: 45}}
  # ROS -> device: level commands. The deadman holds the arm on its path (hold, override 0); servo_on has
  # no safe value: servos off mid-motion is an abrupt stop and the controller's call, not the gateway's.
  hc10_cmd:
    direction: to_device
    deadman: ${deadman}
    fields:
      servo_on:       {type: BOOL, to: {holding: 100}}
      speed_override: {type: UINT, to: {holding: 103}, unit: "%", min: 0, max: 100, on_range: clamp, safe: 0}
      hold:           {type: BOOL, to: {holding: 105}, safe: true}
  # ROS -> device: the command block. Every field is once: written when ROS changes it, never replayed after
  # a reconnect. gatewayd writes a segment's changes in address order, so cmd_id (the highest) goes last
  # and submits the command with the action, job and target already in place.
  hc10_motion:
    direction: to_device
    fields:
      cmd_action: {type: UINT, to: {holding: 130}, min: 1, max: 4, on_range: refuse, once: true}
      cmd_job:    {type: UINT, to: {holding: 131}, min: 0, max: 3, on_range: refuse, once: true}
      cmd_target:
        type: "ARRAY[0..5] OF REAL"
        to: {holding: 132, encoding: float32}
        unit: rad
        min: ${joint_min}
        max: ${joint_max}
        on_range: refuse
        once: true
      cmd_id:     {type: UINT, to: {holding: 144}, once: true}
