# A fleet in a moving world: `companion demo configs/fleet_moving.yaml --fleet 5 --zenoh-tls`.
#
# As configs/fleet_circle.yaml (N vehicles on a circle around the goal point, each flying to the
# antipodal point, so every path crosses the centre at the same altitude), with two MOVING
# obstacles inside the circle. One world publisher (sitl_mock.world) publishes them for every
# vehicle as source "sim", on a world clock that starts when the demo starts and that every
# mock's ground truth shares. Both motions repeat (an orbit and a back-and-forth), so where they
# are when the fleet arrives does not depend on how long the takeoffs took.
version: 1
name: fleet-moving
description: N vehicles crossing a circle to the antipodal point through two moving obstacles
vehicle:
  start_ned_m: [4.0, 0.0, -5.0]   # replaced per vehicle
  radius_m: 0.3                   # each vehicle's own radius (published with its state track)
goal:
  pos_ned_m: [0.0, 0.0, -5.0]     # the circle's centre; replaced per vehicle
  tolerance_m: 0.2
obstacles:
  - id: orbiter                   # circles the centre, where all paths cross, every 36 s
    radius_m: 0.4
    motion: {type: circle, center_ned_m: [0.0, 0.0, -5.0], radius_m: 2.0, speed_m_s: 0.35}
  - id: shuttle                   # back and forth across the circle, 5 m each way, 0.3 m/s
    radius_m: 0.35
    motion:
      type: waypoints
      points_ned_m: [[-2.5, 0.8, -5.0], [2.5, 0.8, -5.0]]
      speed_m_s: 0.3
controller:
  law: default
sim:
  duration_s: 90.0
