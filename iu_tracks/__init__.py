"""iu-tracks: an analytics backend for tracks of people and vehicles seen by video and ground sensors."""

__version__ = "0.1.0"
