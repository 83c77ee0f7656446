"""The thin I/O shell shared by every service: configuration, the Zenoh bus, health, logging."""
