"""Obstacle tracks: schema, sans-I/O codec, pure track table and the Zenoh adapter.

Data flow: Zenoh payload -> `codec.decode_track` -> `table.TrackTable` ->
`companion.types.Obstacles`.
Only `zenoh_io` imports zenoh; `schema`, `keys`, `codec` and `table` are pure, and so is
`companion.geodesy`, which converts ``wgs84`` tracks.
"""
