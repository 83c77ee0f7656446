"""qddhand-wave: an example plug-in of qddhand (task ``wave``, judge ``wave_tracked``,
scenario ``wave``), found by qddhand through its entry points (see pyproject.toml)."""
