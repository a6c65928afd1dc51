# The paper's Section 4.1 scenario flown by the daemon on a PX4 vehicle (or `sitl-mock`).
#
#   sitl-mock --autopilot px4 --scenario configs/paper_sec41.yaml --udp-listen 127.0.0.1:14580 \
#             --udp-target 127.0.0.1:14540 --param COM_OBL_RC_ACT=5
#   companion run configs/missions/sec41_px4.yaml
#
# COM_OBL_RC_ACT=5 (Hold when our setpoints stop), on a real PX4 too: the daemon refuses the
# default 0 (Position mode flies the pilot's sticks; an idle throttle descends).
#
# `engagement: wait`: the daemon streams neutral setpoints and waits until the pilot switches
# to OFFBOARD; then it arms (if needed), climbs to takeoff_height_m and flies the goals.
version: 1
name: sec41-px4
connection:
  url: udpin:127.0.0.1:14540        # PX4 SITL's onboard link sends to 14540
  connect_timeout_s: 30
  vehicle_system_id: null           # e.g. 1: fly only that autopilot (null: the first heard)
  reconnect_initial_s: 0.25         # tcp/serial: first wait before reopening a lost link
  reconnect_max_s: 5.0              # ... doubling up to this (jittered)
  # signing:                        # MAVLink 2 signing (README "The MAVLink link")
  #   key_file: /etc/blf-companion/signing.key      # 64 hex digits, chmod 600
  #   timestamp_file: null          # default: $STATE_DIRECTORY/signing.timestamp, else <key>.timestamp
  #   link_id: 0
autopilot: px4                      # refuse to fly anything else
control:
  rate_hz: 50
  pose_rate_hz: 50
  phase_lock: true                  # slew the tick grid to sit just after the pose arrivals
  early_wake: true                  # start the tick on the fresh pose, <= 20 % before its deadline
  early_wake_window: 0.2            # that bound, as a fraction of the period (at most 0.2)
scenario: ../paper_sec41.yaml       # obstacles, vehicle limits and the default goal
obstacle_clock: vehicle             # scripted obstacles start at the vehicle's boot
engagement: wait
takeoff_height_m: 8.0               # the scenario starts 8 m up
end_action: hold
failsafe:
  pose_timeout_s: 0.3
  heartbeat_timeout_s: 5.0
  overrun_streak: 5
  actions: {pose_stale: hold, heartbeat_lost: hold, command_invalid: hold, safety_zone: hold,
            geofence: rtl, overrun: hold, obstacles_stale: hold, min_height: hold}
  on_stop: hold
  modes: {px4: {hold: AUTO.LOITER, land: AUTO.LAND, rtl: AUTO.RTL}}   # no stick modes
  min_height_margin_m: 0.5          # min_height fires below vehicle.min_height_m - this
  max_setpoint_loss_s: 1.0          # refuse COM_OF_LOSS_T above it (null: no check)
# The default law flies inside the geofence and above vehicle.min_height_m, 0.3 m in from each
# (controller.safety.keep_in_margin_m); the geofence failsafe acts only if the vehicle leaves it.
geofence: {type: cylinder, center_ne_m: [0, 0], radius_m: 30, min_height_m: -1, max_height_m: 20}
vehicle: {min_height_m: 1.0}        # lowest height above home the law flies (default 1 m)
# The autopilot's velocity response (tau, command delay), fitted in flight. Until the fit is
# confident the safety filter assumes the scenario's limits.tau_s; then the slower of that and
# the identified tau (never faster). `companion identify LOG` fits a flight log offline.
identification:
  enabled: true
  predict_delay: true               # the law sees the state the delay from now
  lead_goal: true                   # ...and the goal led by tau x velocity (no goal overshoot)
  warn_ratio: 1.5                   # warn once when the vehicle is 1.5x slower than configured
  max_delay_s: 0.4
  memory_s: 60                      # half-life, in seconds of flight with speed changes
  correct_drift: true               # no obstacle within 2 m, filter idle: take the estimate's
  drift_min_clearance_m: 2.0        #   drift (position beyond velocity) off the command
  max_drift_correction_m_s: 1.0
flight_log: out/sec41_px4.csv       # the whole run, tick by tick (null on a board: use flight_logs)
flight_logs:                        # one CSV per flight (arming to disarming), oldest deleted
  dir: null                         # null: $LOGS_DIRECTORY under systemd, else off
  max_flights: 100
  max_total_mb: 500
log: {level: info, format: text}    # format json: one JSON object a line ($BLF_LOG_LEVEL, $BLF_LOG_FORMAT)
status_socket: null                 # companion status; null: $RUNTIME_DIRECTORY/status.sock under systemd
