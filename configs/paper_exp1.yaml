# The paper's first experiment (Section 4.2, Fig. 5-6), flown indoors about 1 m above the floor.
#
# Start (x, y, z, theta, psi) = (-1.9, -0.48, 0.9, 0, pi/2), goal (1.6, 1.7, 1, 0, pi/2). The paper's
# z values are heights (z up), so in NED they are z = -0.9 and -1.0. Two virtual obstacles move with
# model (1) at 0.3 m/s and 0.65 rad/s (circles of radius 0.46 m) at constant altitude. The paper
# does not give their centres, phases or radii: ours are centred on the straight start-goal line at
# 1/3 and 2/3 of the way, with 0.3 m safety spheres and opposite phases.
version: 1
name: paper-exp1
description: Paper experiment 1, two circling obstacles at 0.3 m/s and 0.65 rad/s
vehicle:
  start_ned_m: [-1.9, -0.48, -0.9]
  start_yaw_deg: 90.0
  min_height_m: 0.5             # flown ~1 m above an indoor floor: the law stays above 0.8 m
goal:
  pos_ned_m: [1.6, 1.7, -1.0]
  yaw_deg: 90.0
  tolerance_m: 0.15
obstacles:
  - id: virtual-1
    radius_m: 0.3
    # Circle centre (-0.73, 0.25): start 0.4615 m West of it, heading North, turning East.
    motion: {type: unicycle, start_ned_m: [-0.73, -0.2115, -0.95], heading_deg: 0.0, speed_m_s: 0.3, yaw_rate_rad_s: 0.65}
  - id: virtual-2
    radius_m: 0.3
    # Circle centre (0.43, 0.97): start 0.4615 m East of it, heading South, turning West.
    motion: {type: unicycle, start_ned_m: [0.43, 1.4315, -0.95], heading_deg: 180.0, speed_m_s: 0.3, yaw_rate_rad_s: 0.65}
controller:
  # default: holonomic BLF + lag-aware safety filter (see README). The paper's own law:
  # paper_exact (as published, corrected) or paper_limited (clipped to the vehicle's limits).
  law: default
sim:
  duration_s: 40.0
