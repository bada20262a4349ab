"""Ground station: reference commands and status over MAVLink, the zenoh -> rerun bridge."""
