"""Zenoh sessions for the processes: configuration from flags or files, and the shared flags."""
