# Section 4.1 of the paper: three moving spheres between the start and the goal.
#
# The paper gives the start (x, y, z, theta, psi) = (-3, -6, -3, 0, 0), the goal at the origin and
# the gains, but not the obstacle trajectories: the three below are our choice, each crossing the
# straight start-goal line (at 1/4, 1/2 and 3/4 of the way) just when the vehicle passes.
# The whole scene is shifted 5 m up (NED z - 5) so that the same file flies on sitl_mock, whose
# ground is at z = 0; the control law is invariant to that translation.
version: 1
name: paper-sec41
description: Paper Section 4.1, three moving obstacles (trajectories chosen by us), shifted 5 m up
vehicle:
  start_ned_m: [-3.0, -6.0, -8.0]
  start_yaw_deg: 0.0
goal:
  pos_ned_m: [0.0, 0.0, -5.0]
  yaw_deg: 0.0
  tolerance_m: 0.2
obstacles:
  # Each obstacle is timed to cross the straight start-goal line when a vehicle flying it
  # straight would be there (1/4, 1/2 and 3/4 of the way at about 1.4 s, 2.4 s and 3.3 s).
  - id: sphere-1
    radius_m: 0.5
    # Crosses the 1/4 point horizontally, perpendicular to the line, at 0.5 m/s.
    motion: {type: linear, start_ned_m: [-2.876, -4.187, -7.25], vel_ned_m_s: [0.447, -0.224, 0.0]}
  - id: sphere-2
    radius_m: 0.6
    # Rises and sinks through the midpoint at 0.4 m/s.
    motion:
      type: waypoints
      points_ned_m: [[-1.5, -3.0, -5.54], [-1.5, -3.0, -7.46]]
      speed_m_s: 0.4
  - id: sphere-3
    radius_m: 0.4
    # Circles at 0.6 m/s through the 3/4 point, passing 0.4 m from the goal's own zone.
    motion: {type: circle, center_ned_m: [-0.303, -0.606, -5.75], radius_m: 1.0, speed_m_s: 0.6, phase_deg: 130.0}
controller:
  # default: holonomic BLF + lag-aware safety filter (see README). The paper's own law:
  # paper_exact (as published, corrected) or paper_limited (clipped to the vehicle's limits).
  law: default
  # How the default law is evaluated: python, compiled (numba, blf-companion[fast]) or auto
  # (compiled where numba is installed); the same commands bit for bit. Unset: python in the
  # daemon, auto in `companion sim`.
  # backend: auto
  # The filter's evasion backup for fast obstacles (README "The default law", item 3): on by
  # default; where an obstacle closes faster than the filter allows it checks that an escape
  # stays open, and flies the best one when none would.
  # safety: {evade: true, evade_margin_m: 0.1, evade_horizon_s: 2.0}
sim:
  duration_s: 40.0
