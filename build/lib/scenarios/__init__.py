"""Scenarios, shared data: the ``*.toml`` files, their loader and the schedules they imply.

Read by the coordinator's tasks and physics' judges alike (neither imports the other) and
by the tools, which validate a whole scenario before starting any process.
"""
