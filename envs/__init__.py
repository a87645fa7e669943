"""The simulated world as data (MJCF in `xml/`) and task code (`tasks/`)."""
