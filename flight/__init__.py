"""Everything about the aircraft: MAVLink link, typed telemetry, autopilot adapters,
pose fusion, camera model, pixel<->world geometry and geodesy."""
