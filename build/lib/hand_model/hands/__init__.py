"""Packaged hand parameter files, NAME.toml each (hand_model.params.load_params(NAME))."""
