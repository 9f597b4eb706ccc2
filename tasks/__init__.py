"""Custom MJCF tasks: UR5-reach and Connector-insert."""
