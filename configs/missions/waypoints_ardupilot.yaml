# Three goals in a row on ArduCopter (SITL's TCP port), the last one given as latitude,
# longitude and altitude (converted with the vehicle's EKF origin), then land.
#
#   sitl-mock --autopilot ardupilot --tcp-listen 127.0.0.1:5760 --param GUID_TIMEOUT=1
#   companion run configs/missions/waypoints_ardupilot.yaml
#
# GUID_TIMEOUT=1 on a real ArduCopter too: with its default 3 s a dead daemon's vehicle flies
# its last velocity 3 s on, and the daemon refuses to engage (failsafe.max_setpoint_loss_s 1 s).
# The hold is BRAKE (LOITER flies the sticks).
version: 1
name: waypoints-ardupilot
connection: {url: "tcp:127.0.0.1:5760"}
autopilot: ardupilot
engagement: auto                    # GUIDED, arm, MAV_CMD_NAV_TAKEOFF, go (bench / SITL only)
takeoff_height_m: 3.0
obstacles:
  - id: pole
    radius_m: 0.6
    motion: {type: static, pos_ned_m: [5.0, 0.2, -3.0]}
  - id: drone
    radius_m: 0.5
    motion: {type: circle, center_ned_m: [8.0, 4.0, -3.5], radius_m: 2.0, speed_m_s: 0.5}
vehicle_radius_m: 0.25
goals:
  - {pos_ned_m: [10.0, 0.0, -3.0], yaw_deg: 0, tolerance_m: 0.5}
  - {pos_ned_m: [10.0, 8.0, -4.0], yaw_deg: 90, tolerance_m: 0.5}
  - {lat_deg: 47.397742, lon_deg: 8.545594, alt_amsl_m: 491.0, tolerance_m: 0.3}   # home, 3 m up
arrival_tolerance_m: 0.3
end_action: land
geofence: {type: box, min_ned_m: [-20, -20, -15], max_ned_m: [30, 30, 1]}
flight_log: out/waypoints_ardupilot.csv
