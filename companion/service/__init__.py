"""Running as a service on the companion board: systemd notify and watchdog, status, logs."""
