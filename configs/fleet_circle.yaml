# Base scenario of `companion demo --fleet N`: N vehicles on a circle around the goal point, each
# flying to the antipodal point, so every path crosses the centre at the same altitude.
#
# The fleet demo ignores `vehicle.start_ned_m` and replaces the goal per vehicle: vehicle k
# starts at angle 360k/N degrees on the circle (--fleet-radius, 4 m) around `goal.pos_ned_m` and
# flies to the opposite point, facing its direction of travel. One world publisher
# (sitl_mock.world) publishes the obstacle below over Zenoh as source "sim" on the clock every
# mock's ground truth shares, and the daemons avoid it and each other (their state tracks).
# Obstacles may move: configs/fleet_moving.yaml.
version: 1
name: fleet-circle
description: N vehicles crossing a circle to the antipodal point, one static obstacle off centre
vehicle:
  start_ned_m: [4.0, 0.0, -5.0]   # replaced per vehicle
  radius_m: 0.3                   # each vehicle's own radius (published with its state track)
goal:
  pos_ned_m: [0.0, 0.0, -5.0]     # the circle's centre; replaced per vehicle
  tolerance_m: 0.2
obstacles:
  - id: pylon
    radius_m: 0.4
    motion: {type: static, pos_ned_m: [0.0, 2.0, -5.0]}
controller:
  law: default
sim:
  duration_s: 60.0
