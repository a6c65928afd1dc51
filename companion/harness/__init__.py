"""Flights against the mock vehicle on loopback: what ``companion demo`` and the tests fly.

Above the composition root (`companion.app`) and beside the CLI: it starts `sitl_mock`
processes, runs daemons on loopback links until they are done, and judges the flight from the
MOCK's ground truth, never from what the daemon believes. The CLI only parses, calls this and
prints.

* `mock`: `MockProcess` (sitl_mock in a process of its own), `mock_config`, loopback Zenoh set-up.
* `flight`: `run_demo` (one vehicle), `demo_mission`, `summarize`, `fly_daemons` (the supervisor).
* `fleet`: `run_fleet` (N vehicles avoiding each other), `fleet_scenarios`.
* `separation`: `min_pairwise_separation`, the fleet's judge.
* `world`: the fleet's world publisher and Zenoh router processes and its network plan.
"""
