# Section 4.1 flown with its obstacles delivered ONLY as tracks over Zenoh (as in the field).
#
#   companion run configs/missions/sec41_tracks_px4.yaml      # listens on tcp/127.0.0.1:7447
#   sitl-mock --autopilot px4 --scenario configs/paper_sec41.yaml --udp-listen 127.0.0.1:14580 \
#             --udp-target 127.0.0.1:14540 --zenoh-connect tcp/127.0.0.1:7447 \
#             --zenoh-multicast off --scenario-clock at-start --param COM_OBL_RC_ACT=5
#
# The scenario still gives the goal and the vehicle limits; its scripted obstacles are NOT used
# (obstacles_from: tracks), they arrive from the mock's publisher as source "sim".
version: 1
name: sec41-tracks-px4
connection:
  url: udpin:127.0.0.1:14540
  connect_timeout_s: 30
autopilot: px4
scenario: ../paper_sec41.yaml
obstacles_from: tracks
engagement: wait
takeoff_height_m: 8.0
end_action: hold
zenoh:
  mode: peer
  listen_endpoints: ["tcp/127.0.0.1:7447"]
  multicast_scouting: false          # explicit endpoints only
tracks:
  key_prefix: blf
  local_origin: home                 # the mock's local NED origin
  max_age_s: 1.0                     # a track not updated for 1 s is dropped
  covariance_sigmas: 3.0             # radius + 3 sigma of the reported position covariance
  required_sources: [sim]            # silence of the mock's tracks is stale input...
  source_timeout_s: 1.0              # ...after 1 s
  publish: {vehicle_id: uav1, radius_m: 0.5, state_rate_hz: 10.0, telemetry_rate_hz: 1.0}
failsafe:
  actions: {obstacles_stale: hold}   # ...and the vehicle holds (the autopilot's own hold mode)
  on_stop: hold
flight_log: out/sec41_tracks_px4.csv
