"""The link process."""
