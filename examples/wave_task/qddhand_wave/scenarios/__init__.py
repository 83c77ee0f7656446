"""The plug-in's scenario files (entry point group ``qddhand.scenarios``): ``wave.toml``."""
