"""The viewer process: one hand's streams, live, in Foxglove (``qddhand view``)."""
