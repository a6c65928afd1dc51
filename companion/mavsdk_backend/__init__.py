"""The MAVSDK vehicle backend (``connection.backend: mavsdk``): `MavsdkVehicle` and its codec."""
