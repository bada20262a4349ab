"""The message contract shared by every process: state order, units, envelope, artifact schema."""
