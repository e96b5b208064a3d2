"""eyerl: learning where to look in order to act."""

__version__ = "0.1.0"
