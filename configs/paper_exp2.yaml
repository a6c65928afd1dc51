# The paper's second experiment (Section 4.2, Fig. 7-8), flown indoors about 1 m above the floor.
#
# Start (x, y, z, theta, psi) = (-1.9, -0.48, 0.9, 0, pi/2), goal (2, 2, 1, 0, 0); z values are
# heights, so NED z = -0.9 and -1.0. Two virtual obstacles move with model (1) at 0.5 m/s and
# 1 rad/s (circles of radius 0.5 m) at constant altitude. Centres, phases and radii are ours: on the
# straight start-goal line at 1/3 and 2/3 of the way, 0.3 m safety spheres, opposite phases.
version: 1
name: paper-exp2
description: Paper experiment 2, two circling obstacles at 0.5 m/s and 1 rad/s
vehicle:
  start_ned_m: [-1.9, -0.48, -0.9]
  start_yaw_deg: 90.0
  min_height_m: 0.5             # flown ~1 m above an indoor floor: the law stays above 0.8 m
goal:
  pos_ned_m: [2.0, 2.0, -1.0]
  yaw_deg: 0.0
  tolerance_m: 0.15
obstacles:
  - id: virtual-1
    radius_m: 0.3
    # Circle centre (-0.57, 0.35): start 0.5 m West of it, heading North, turning East.
    motion: {type: unicycle, start_ned_m: [-0.57, -0.15, -0.95], heading_deg: 0.0, speed_m_s: 0.5, yaw_rate_rad_s: 1.0}
  - id: virtual-2
    radius_m: 0.3
    # Circle centre (0.73, 1.17): start 0.5 m East of it, heading South, turning West.
    motion: {type: unicycle, start_ned_m: [0.73, 1.67, -0.95], heading_deg: 180.0, speed_m_s: 0.5, yaw_rate_rad_s: 1.0}
controller:
  # default: holonomic BLF + lag-aware safety filter (see README). The paper's own law:
  # paper_exact (as published, corrected) or paper_limited (clipped to the vehicle's limits).
  law: default
sim:
  duration_s: 40.0
