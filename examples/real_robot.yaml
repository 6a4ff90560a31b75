# RoboMatch real robot configuration (format version 1), read by RealRobot.from_config and
# `robomatch teleop --config examples/real_robot.yaml`. Units SI; angles in degrees only where
# the key says _deg. Device names below follow the Interbotix/ALOHA udev rules; use yours.
version: 1

# Follower arms (ViperX-300 6DOF), one U2D2 each, Interbotix servo IDs 1-9.
arms:
  left:
    port: /dev/ttyDXL_puppet_left
    baudrate: 1000000
    latency_ms: 16          # the FTDI latency timer (set it to 1 ms in udev for faster cycles)
  right:
    port: /dev/ttyDXL_puppet_right
max_step_deg: 5.0           # largest change of a follower joint target per 20 ms step

# AgileX Tracer base on CAN (bring it up: ip link set can0 up type can bitrate 500000).
base:
  channel: can0
  interface: socketcan
  max_linear: 0.5           # m/s, operating limit (the base itself allows 1.8)
  max_angular: 1.0          # rad/s
  track: 0.5                # m, wheel track for odometry

# End-effector IMUs: wt901 (serial packet stream) or bno055 (UART register protocol).
ee_imus:
  left: {kind: wt901, port: /dev/ttyIMU_left, baudrate: 115200}
  right: {kind: wt901, port: /dev/ttyIMU_right, baudrate: 115200}

# Cameras: a device index, a /dev/video path or a stream URL.
cameras:
  cam_high: {source: /dev/video0, fps: 30}
  cam_left_wrist: {source: /dev/video2, fps: 30}
  cam_right_wrist: {source: /dev/video4, fps: 30}
image_shape: [480, 640]
camera_max_age_s: 0.2       # refuse to observe with a frame older than this

# The teleoperation cockpit: WidowX-250 leader arms and the two foot-pedal IMUs.
cockpit:
  leaders:
    left: {port: /dev/ttyDXL_master_left}
    right: {port: /dev/ttyDXL_master_right}
  pedals:
    left: {kind: wt901, port: /dev/ttyIMU_pedal_left}    # pitch -> forward/backward speed
    right: {kind: wt901, port: /dev/ttyIMU_pedal_right}  # pitch -> turn rate
