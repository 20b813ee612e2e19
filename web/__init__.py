"""Operator UI (viser), bound to the server's state snapshots and command API."""
