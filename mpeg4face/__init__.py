"""mpeg4face: a real-time MPEG-4 face decoder."""
__version__ = "0.1.0"
